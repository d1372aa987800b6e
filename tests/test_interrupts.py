"""Ctrl-C and SIGTERM in the middle of a simulation step (interrupts.py).

A signal is taken at the end of the step it arrived in, so that it is never raised inside a
law's callback or pybind11's argument conversion (where it turned into a ``TypeError`` and an
``internal error`` exit). The signals here are raised from inside a law's ``compute`` with
``signal.raise_signal``, which runs the Python handler before it returns.
"""

import json
import signal

import numpy as np
import pytest

import projservo_drake as ps
from projservo_drake import interrupts
from projservo_drake.logs import load_log
from tests.paths import ROLL180


def _short(out_s=3.0):
    return ps.load_scenario(
        ROLL180,
        overrides=[
            "task.goal.angle_deg=20",
            f"duration_s={out_s}",
            "arm_interface.kind=kinematic",
            "controller.name=stacked_pinv_calibrated",
        ],
    )


class Signals(ps.ControllerBlock):
    """Zero command; at the first frame after 0.5 s it raises ``SIGNALS`` from inside its
    ``compute`` and records whether ``compute`` went on to its end."""

    SIGNALS: tuple = (signal.SIGINT,)
    finished: list = []

    def compute_step(self, context, discrete_state, obs, goal, q):
        self._t = context.get_time()
        return super().compute_step(context, discrete_state, obs, goal, q)

    def compute(self, obs, goal, q):
        if self._t > 0.5 and not Signals.finished:
            for s in self.SIGNALS:
                signal.raise_signal(s)
            Signals.finished.append(self._t)
        return np.zeros(6)


@pytest.fixture
def law():
    Signals.finished = []
    yield Signals


def test_a_ctrl_c_inside_a_law_ends_the_step_then_interrupts_with_the_log(law, tmp_path):
    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        ps.run_scenario(_short(), controller=law, out_dir=tmp_path)
    # The law's compute ran to its end: the signal was not raised inside it.
    assert len(law.finished) == 1 and 0.5 < law.finished[0] < 1.0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] == "interrupted", m
    assert m["controller_status"] != "internal_error"  # the arm was not stopped as a law bug
    assert law.finished[0] <= m["sim_time_s"] < law.finished[0] + 0.1
    log = load_log(tmp_path)
    assert log["t"][-1] <= m["sim_time_s"] + 1e-9 and np.all(np.diff(log["t"]) > 0)
    assert signal.getsignal(signal.SIGINT) is before  # the handler is given back


def test_sigterm_under_the_command_lines_handlers_is_terminated(law, tmp_path):
    law.SIGNALS = (signal.SIGTERM,)
    try:
        n = interrupts.signals_received()
        with interrupts.command_line_handlers():
            with pytest.raises(interrupts.Terminated):
                ps.run_scenario(_short(), controller=law, out_dir=tmp_path)
        assert interrupts.signals_received() == n + 1
    finally:
        law.SIGNALS = (signal.SIGINT,)
    assert len(law.finished) == 1
    assert (tmp_path / "error.txt").read_text().startswith("interrupted (Terminated)")


def test_a_second_signal_in_the_same_step_is_taken_at_once(law, tmp_path):
    law.SIGNALS = (signal.SIGINT, signal.SIGINT)
    try:
        with pytest.raises(KeyboardInterrupt):
            ps.run_scenario(_short(), controller=law, out_dir=tmp_path)
    finally:
        law.SIGNALS = (signal.SIGINT,)
    assert law.finished == []  # raised inside compute, at the second raise_signal


def _simulator():
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.primitives import ConstantVectorSource

    return Simulator(ConstantVectorSource([1.0]))


def test_only_python_handlers_are_deferred_and_all_are_restored():
    sim = _simulator()
    old = signal.signal(signal.SIGTERM, signal.SIG_DFL)
    try:
        before = signal.getsignal(signal.SIGINT)
        with interrupts.deferred_signals(sim):
            assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
            assert signal.getsignal(signal.SIGINT) is not before
        assert signal.getsignal(signal.SIGINT) is before
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    finally:
        signal.signal(signal.SIGTERM, old)


def test_a_signal_pending_when_the_block_ends_is_handled_there():
    sim = _simulator()
    with pytest.raises(KeyboardInterrupt):
        with interrupts.deferred_signals(sim):
            signal.raise_signal(signal.SIGINT)  # recorded only
            reached = True
    assert reached


def test_as_interruption_turns_an_error_after_a_signal_into_it():
    n = interrupts.signals_received()
    e = TypeError("incompatible function arguments")
    assert interrupts.as_interruption(e, n) is e  # no signal since n
    with pytest.raises(interrupts.Terminated):
        interrupts._on_signal(signal.SIGTERM, None)
    new = interrupts.as_interruption(e, n)
    assert isinstance(new, interrupts.Terminated) and new.__cause__ is e
    with pytest.raises(KeyboardInterrupt):
        interrupts._on_signal(signal.SIGINT, None)
    new = interrupts.as_interruption(e, n)
    assert type(new) is KeyboardInterrupt
    assert interrupts.as_interruption(new, n) is new  # already an interruption
    assert interrupts.as_interruption(e, interrupts.signals_received()) is e


def test_a_signal_while_the_results_are_written_is_taken_once_they_are_whole(tmp_path, monkeypatch):
    from projservo_drake import simulate

    real_save = simulate.save_log

    def save_log_signalled(path, log):
        signal.raise_signal(signal.SIGINT)  # in the middle of writing the results
        real_save(path, log)

    monkeypatch.setattr(simulate, "save_log", save_log_signalled)
    with pytest.raises(KeyboardInterrupt):
        ps.run_scenario(_short(0.5), out_dir=tmp_path)
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["status"] not in ("error", "interrupted") and m["sim_time_s"] > 0  # the run's own
    assert load_log(tmp_path)["t"][-1] <= m["sim_time_s"] + 1e-9  # its log beside it
    assert not (tmp_path / "error.txt").exists()
