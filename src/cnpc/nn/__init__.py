"""Neural networks: the modified Elman cell of the posture identifier and its excitation (chapter 4)."""
