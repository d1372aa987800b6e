"""Control laws as pure functions (no Drake): the paper's direct control (direct.py, [26]-[32])."""
