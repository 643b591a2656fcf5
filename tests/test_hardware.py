"""Boe-Bot conversions against the thesis's figures, the servo fit, the EEPROM budget, and a golden program."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import cnpc
from cnpc.hardware import (
    ExportError,
    ServoCurve,
    duration_argument,
    fit_servo_curve,
    pbasic_program,
    pulses_per_sample,
    servo_table,
    wheel_rpm,
)
from cnpc.hardware.boebot import EEPROM_BYTES, max_samples

GOLDEN = Path(__file__).parent / "golden" / "boebot_short.bs2"


def test_table_7_2_duration_arguments():
    np.testing.assert_array_equal(duration_argument(np.array([1.3, 1.5, 1.7])), [650, 750, 850])


def test_servo_curve_7_4_ends_and_centre():
    curve = ServoCurve()
    ends = curve.pulse_ms(np.array([-48.0, 0.0, 48.0]))
    assert ends[0] == pytest.approx(1.3, abs=0.02)  # Fig. 7.6: about 1.3 ms at −48 RPM
    assert ends[1] == pytest.approx(1.4998)
    assert ends[2] == pytest.approx(1.7, abs=0.02)
    # (7.4) by hand at 20 RPM: (−6e-7·20⁴ + 2e-4·20³ + 1.4e-3·20² − 1.34e-2·20 + 149.98) / 100
    assert curve.pulse_ms(20.0) == pytest.approx((-0.096 + 1.6 + 0.56 - 0.268 + 149.98) / 100)


def test_rpm_7_5_7_6_mirror_the_left_wheel():
    right, left = wheel_rpm(np.array([0.033 * 2 * np.pi / 60]), np.array([0.033 * 2 * np.pi / 60]), 0.033)
    assert right[0] == pytest.approx(1.0) and left[0] == pytest.approx(-1.0)


def test_pulses_per_sample_7_2_7_3():
    # 1.5 + 1.5 + 20 + 1.6 = 24.6 ms a loop, 0.5 s / 24.6 ms = 20.3 → 20 (§7.3.1).
    assert pulses_per_sample(np.array([750]), np.array([750]), 0.5, ServoCurve()).tolist() == [20]
    # Shorter loops fit more pulses: 1.3 + 1.3 + 21.6 = 24.2 ms → 20.66 → 21.
    assert pulses_per_sample(np.array([650]), np.array([650]), 0.5, ServoCurve()).tolist() == [21]
    assert pulses_per_sample(np.array([750]), np.array([750]), 1.0, ServoCurve()).tolist() == [41]


def test_speeds_beyond_the_servo_are_clamped_and_counted():
    fast = 0.3  # m/s, 86.8 RPM
    table = servo_table(np.array([[fast, fast], [0.0, 0.0]]), 0.5, 0.033)
    # The first sample sends the mean of 0.3 and 0 m/s: 0.15 m/s, 43.4 RPM, within range.
    assert table.clamped_count == 0
    np.testing.assert_allclose(table.rpm[0], [43.4, -43.4], atol=0.1)
    over = servo_table(np.array([[fast, -fast]] * 2), 0.5, 0.033)
    np.testing.assert_allclose(over.rpm[:, 0], 48.0)
    np.testing.assert_allclose(over.rpm[:, 1], 48.0)  # the left wheel backwards: positive RPM, clamped
    assert over.clamped_count == 4


def test_reverse_swaps_the_sense_of_both_servos():
    speeds = np.array([[0.1, 0.1]] * 3)
    thesis, parallax = servo_table(speeds, 0.5, 0.033), servo_table(speeds, 0.5, 0.033, reverse=True)
    assert np.all(thesis.duration[:, 0] > 750) and np.all(thesis.duration[:, 1] < 750)
    assert np.all(parallax.duration[:, 0] < 750) and np.all(parallax.duration[:, 1] > 750)


def test_a_stopped_robot_sends_the_centre_pulse():
    table = servo_table(np.zeros((4, 2)), 0.5, 0.033)
    np.testing.assert_array_equal(table.duration, 750)
    np.testing.assert_allclose(table.loop_seconds(ServoCurve()), 20 * 0.0246)


def test_servo_fit_round_trips():
    rpm = np.linspace(-48, 48, 25)
    truth = ServoCurve()
    fitted = fit_servo_curve(rpm, truth.pulse_ms(rpm))
    np.testing.assert_allclose(fitted.coefficients, truth.coefficients, rtol=1e-6, atol=1e-12)
    assert fitted.max_rpm == 48.0
    rng = np.random.default_rng(3)
    noisy = fit_servo_curve(rpm, truth.pulse_ms(rpm) + rng.normal(0, 0.002, rpm.size))
    assert np.max(np.abs(noisy.pulse_ms(rpm) - truth.pulse_ms(rpm))) < 0.004


def test_servo_fit_refuses_bad_measurements():
    with pytest.raises(ValueError, match="distinct speeds"):
        fit_servo_curve([0, 10, 20], [1.5, 1.55, 1.6])
    with pytest.raises(ValueError, match="finite"):
        fit_servo_curve([0, 10, 20, 30, np.nan], [1.5, 1.55, 1.6, 1.65, 1.7])
    with pytest.raises(ValueError, match="increase"):
        fit_servo_curve(np.linspace(-48, 48, 9), np.linspace(1.7, 1.3, 9))


def test_eeprom_budget():
    assert max_samples() == (EEPROM_BYTES - 256) // 3 == 597
    fits = servo_table(np.zeros((597, 2)), 0.5, 0.033)
    assert "597 samples" in pbasic_program(fits)
    with pytest.raises(ExportError, match="at most 597 samples fit"):
        pbasic_program(servo_table(np.zeros((598, 2)), 0.5, 0.033))


def short_table():
    speeds = np.array([[0.0, 0.0], [0.05, 0.04], [0.1, 0.12], [0.12, 0.08], [0.02, 0.0]])
    return servo_table(speeds, 0.5, 0.033)


def test_program_matches_the_golden_file():
    # To regenerate after a deliberate change: write pbasic_program(short_table(), "short") to GOLDEN.
    assert pbasic_program(short_table(), "short") == GOLDEN.read_text()


# The PBASIC 2.5 reserved words (BASIC Stamp Syntax and Reference Manual 2.2, Appendix B): commands,
# declarations, operators, formatters and the predefined variables and pin names.
PBASIC_RESERVED = set(
    """
    AUXIO BRANCH BUTTON COUNT DEBUG DEBUGIN DO LOOP WHILE UNTIL DTMFOUT EEPROM END EXIT FOR TO STEP NEXT
    FREQOUT GET GOSUB GOTO HIGH I2CIN I2COUT IF THEN ELSE ELSEIF ENDIF INPUT IOTERM LCDCMD LCDIN LCDOUT
    LOOKDOWN LOOKUP LOW MAINIO NAP ON OUTPUT OWIN OWOUT PAUSE POLLIN POLLMODE POLLOUT POLLRUN POLLWAIT POT
    PULSIN PULSOUT PUT PWM RANDOM RCTIME READ RETURN REVERSE RUN SELECT CASE ENDSELECT SERIN SEROUT
    SHIFTIN SHIFTOUT SLEEP STOP STORE TOGGLE WRITE XIN XOUT DATA CON VAR PIN
    AND OR XOR NOT ABS ATN COS DCD HYP NCD SIN SQR MAX MIN DIG REV BIT NIB BYTE WORD
    LOWBYTE HIGHBYTE LOWBIT HIGHBIT LOWNIB HIGHNIB BYTE0 BYTE1 NIB0 NIB1 NIB2 NIB3
    ASC BIN DEC HEX IHEX ISHEX ISBIN REP SBIN SDEC SHEX SKIP STR WAIT WAITSTR NUM SNUM SPSTR
    CR LF CLS HOME BELL BKSP TAB CLREOL CLRDN CRSRXY CRSRLF CRSRRT CRSRUP CRSRDN CRSRX CRSRY
    INS OUTS DIRS INL INH INA INB INC IND OUTL OUTH OUTA OUTB OUTC OUTD DIRL DIRH DIRA DIRB DIRC DIRD
    """.split()
    + [f"{p}{i}" for p in ("IN", "OUT", "DIR", "BIT") for i in range(16)]
    + [f"B{i}" for i in range(26)]
    + [f"W{i}" for i in range(13)]
)


def test_program_is_well_formed_pbasic():
    program = pbasic_program(short_table(), "short")
    lines = program.splitlines()
    assert lines[:2] == ["' {$STAMP BS2}", "' {$PBASIC 2.5}"]
    assert program.count("PULSOUT 13, leftWidth") == 1 and program.count("PULSOUT 12, rightWidth") == 1
    assert "PAUSE 20" in program and lines[-1] == "END"
    assert program.count("FOR ") == program.count("NEXT") == 2
    assert all(len(line) < 200 for line in lines)
    assert program.isascii()
    code = [line.split("'")[0].strip() for line in lines]
    declared = {}
    for line in code:
        words = line.split()
        if len(words) >= 2 and words[1].upper() in ("VAR", "CON", "DATA"):
            assert words[0].upper() not in declared, f"{words[0]} declared twice"
            declared[words[0].upper()] = words[1].upper()
    assert set(declared.values()) == {"VAR", "CON", "DATA"}
    clash = {name for name in declared if name in PBASIC_RESERVED}
    assert not clash, f"declared names that are PBASIC 2.5 reserved words: {clash}"
    for line in code:
        words = line.split()
        body = line if not (len(words) >= 2 and words[1].upper() in ("VAR", "CON", "DATA")) else ""
        for name in re.findall(r"[A-Za-z_][A-Za-z0-9_]*", body):
            assert name.upper() in PBASIC_RESERVED or name.upper() in declared, f"{name!r} is used but not declared"


def test_export_run_writes_program_table_and_plot(tmp_path):
    square = {
        "trajectory": {"kind": "square"},
        "robot": {"limit_wheel_speed": True},
        "controller": {"kind": "kanayama"},
    }
    run_dir = cnpc.run(square).save(tmp_path / "sq")
    done = cnpc.export_boebot(run_dir)
    assert done.program == run_dir / "boebot.bs2"
    assert done.table.samples == 65 and done.table.clamped_count == 0
    header, *rows = done.table_csv.read_text().splitlines()
    assert header.startswith("sample,t,rpm_right") and len(rows) == 65
    assert done.plot.read_bytes()[:4] == b"\x89PNG"
    # Fig. 7.21's trend: moving forward, the right duration sits above 750 and the left below.
    assert np.median(done.table.duration[:, 0]) > 770 and np.median(done.table.duration[:, 1]) < 730
    cnpc.export_boebot(run_dir)  # replacing its own files is fine


def test_export_refuses_bad_folders_and_foreign_files(tmp_path):
    with pytest.raises(ExportError, match="no such results folder"):
        cnpc.export_boebot(tmp_path / "nothing")
    with pytest.raises(ExportError, match="not a cnpc results folder"):
        cnpc.export_boebot(tmp_path)
    run_dir = cnpc.run({"simulation": {"samples": 10}}).save(tmp_path / "run")
    mine = tmp_path / "mine.bs2"
    mine.write_text("' my own program\n")
    with pytest.raises(ExportError, match="not written by cnpc"):
        cnpc.export_boebot(run_dir, mine)
    assert mine.read_text() == "' my own program\n"
    with pytest.raises(ExportError, match=r"must end in \.bs2"):
        cnpc.export_boebot(run_dir, tmp_path / "x.txt")
    (run_dir / "trajectory.csv").write_text("garbage\n1,2\n")
    with pytest.raises(ExportError, match=r"trajectory\.csv"):
        cnpc.export_boebot(run_dir)


def test_export_of_a_long_run_writes_nothing(tmp_path):
    # Kanayama's: the refusal reads only the run's length, and the default controller would first train a
    # feedforward network for the 600-sample reference
    run_dir = cnpc.run({"simulation": {"samples": 600}, "controller": {"kind": "kanayama"}}).save(tmp_path / "long")
    with pytest.raises(ExportError, match="at most 597 samples fit"):
        cnpc.export_boebot(run_dir)
    assert not list(run_dir.glob("boebot.*")) and not list(run_dir.glob(".boebot*"))
