"""Real robots: the Boe-Bot's servos and its BASIC Stamp 2 program (chapter 7)."""

from cnpc.hardware.boebot import ExportError, ServoTable, pbasic_program, servo_table, write_export
from cnpc.hardware.servo import ServoCurve, duration_argument, fit_servo_curve, pulses_per_sample, wheel_rpm

__all__ = [
    "ExportError",
    "ServoCurve",
    "ServoTable",
    "duration_argument",
    "fit_servo_curve",
    "pbasic_program",
    "pulses_per_sample",
    "servo_table",
    "wheel_rpm",
    "write_export",
]
