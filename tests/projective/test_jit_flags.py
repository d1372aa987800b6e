"""_jit.fast_flag_equality: the shortcut in front of numba's flag equality gives numba's result.

numba's own ``TargetConfig.__eq__`` (kept on the shortcut as ``numba_eq``) is the reference:
random pairs of compile flags, with options set to their defaults explicitly, to equal values
that are other objects, and to different values, must compare as numba compares them.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

numba = pytest.importorskip("numba")

from numba.core import targetconfig  # noqa: E402
from numba.core.compiler import Flags  # noqa: E402

from projservo_drake.projective import _jit  # noqa: E402

assert _jit.fast_flag_equality()
_EQ = targetconfig.TargetConfig.__eq__
_NUMBA_EQ = _EQ.numba_eq


def _candidates(name, option):
    """Values an option may be set to: its default (or an equal copy), and others."""
    d = option.default
    if isinstance(d, bool):
        return [d, not d]
    if name == "error_model":
        return ["python", "numpy", "py" + "thon"]  # an equal string built at run time
    if name == "inline":
        return ["never", "always"]  # the setter builds a new InlineOptions each time
    return [d]


_OPTIONS = [(k, _candidates(k, o)) for k, o in Flags.options.items()]


@st.composite
def flags(draw):
    f = Flags()
    for name, values in _OPTIONS:
        if draw(st.booleans()):
            setattr(f, name, values[draw(st.integers(0, len(values) - 1))])
    return f


def test_the_shortcut_is_in_place_once():
    assert getattr(targetconfig.TargetConfig.__eq__, "_projservo_shortcut", False)
    assert _jit.fast_flag_equality()  # a second call changes nothing
    assert targetconfig.TargetConfig.__eq__ is _EQ


@settings(max_examples=400, deadline=None)
@given(flags(), flags())
def test_equality_is_numbas(a, b):
    assert (a == b) == _NUMBA_EQ(a, b)
    assert (b == a) == _NUMBA_EQ(b, a)
    assert (a == a) is True
    if a == b:
        assert hash(a) == hash(b)  # numba's hash is kept, and consistent with equality


def test_a_default_set_explicitly_equals_an_unset_option():
    a, b = Flags(), Flags()
    a.nrt = False  # the default, set: numba compares values, not what was set
    assert a == b and _NUMBA_EQ(a, b)
    b.error_model = "numpy"
    assert a != b and not _NUMBA_EQ(a, b)


def test_other_classes_go_to_numbas_comparison():
    class Other(targetconfig.TargetConfig):
        nrt = targetconfig.Option(type=bool, default=False, doc="")

        def values(self):  # a class of its own values: the shortcut must not apply
            return {"nrt": True}

    a, b = Other(), Other()
    b.nrt = True
    assert (a == b) == _NUMBA_EQ(a, b) is True
    assert Flags().__eq__(object()) is NotImplemented


def test_a_class_with_a_getter_of_its_own_goes_to_numbas_comparison():
    class Always(Flags):
        @property
        def nrt(self):  # not numba's getter: the value is not what _values holds
            return True

    a, b = Always(), Always()
    a._values["nrt"] = False  # set behind the property's back: only numba's __eq__ sees True
    assert (a == b) is _NUMBA_EQ(a, b) is True


# --- _jit.memoized_call_types ---------------------------------------------------------------


def _checked_compiles(sources):
    """Compiles each ``(source, error_model)`` (a fresh njit function, no cache) with a check in
    front of the memo: every question's memo answer (signature, and the implementation that
    lowering will look up) against numba's own. Returns (questions, mismatches)."""
    from numba.core.types import functions

    assert _jit.memoized_call_types()
    memo_get = functions.BaseFunction.get_call_type
    numba_get = memo_get.numba_get_call_type
    asked, wrong = [0], []

    def checking(self, context, args, kws):
        sig = memo_get(self, context, args, kws)
        if sig is not None and not kws:
            impl = self._impl_keys.get(sig.args)
            again = numba_get(self, context, args, kws)
            asked[0] += 1
            if again != sig or self._impl_keys.get(again.args) is not impl:
                wrong.append((str(self), args))
        return sig

    checking._projservo_memo = memo_get._projservo_memo  # (so that it is not wrapped again)
    functions.BaseFunction.get_call_type = checking
    try:
        for k, (src, error_model) in enumerate(sources):
            scope = {"np": np}
            exec(src.replace("def f", f"def f{k}"), scope)
            fn = numba.njit(error_model=error_model, cache=False)(scope[f"f{k}"])
            fn(np.arange(6.0).reshape(2, 3), 2)
    finally:
        functions.BaseFunction.get_call_type = memo_get
    return asked[0], wrong


_SOURCE = """
def f(A, n):
    out = np.empty((n, 3))
    s = 0.0
    for i in range(n):
        for j in range(3):
            out[i, j] = A[i % 2, j] * 2.0 - A[0, j] / (j + 1)
            s += out[i, j]
    return s
"""


def test_the_memo_gives_numbas_answer_under_each_set_of_flags():
    # The same operations under both error models, twice each: the second of each asks the
    # memo what the first asked numba, and np.empty's overload is compiled per error model.
    sources = [(_SOURCE, m) for m in ("python", "numpy", "python", "numpy")]
    asked, wrong = _checked_compiles(sources)
    assert asked > 50 and wrong == []


def test_the_memo_is_in_place_once_and_keeps_numbas_function():
    from numba.core.types import functions

    assert _jit.memoized_call_types()
    f = functions.BaseFunction.get_call_type
    assert _jit.memoized_call_types() and functions.BaseFunction.get_call_type is f
    assert f.numba_get_call_type is not f and not hasattr(f.numba_get_call_type, "_projservo_memo")


# --- _jit.link_only_helpers -----------------------------------------------------------------

_INNER = {"no_cpython_wrapper": True, "no_cfunc_wrapper": True}


def _pair(link_only: bool):
    """A helper and a kernel calling it; the helper through _jit.kernel (link-only) or plain
    numba (code-generated on its own, as numba does)."""
    if link_only:
        deco = _jit.kernel(error_model="python", **_INNER)
    else:
        deco = numba.njit(error_model="python", cache=False, **_INNER)

    def helper(x, out):  # sums, products and a division that raises on zero (python model)
        s = 0.0
        for i in range(x.shape[0]):
            out[i] = x[i] * x[i] - 0.5 * x[i]
            s += out[i]
        return s / x[0]

    helper = deco(helper)

    @numba.njit(error_model="python", cache=False, no_cfunc_wrapper=True)
    def kernel(x):
        out = np.empty(x.shape[0])
        return helper(x, out), out

    return helper, kernel


def test_a_helper_is_linked_only_and_its_kernel_gives_numbas_results_bit_for_bit():
    from numba.core import codegen

    assert _jit.link_only_helpers()
    helper, kernel = _pair(True)
    plain_helper, plain = _pair(False)
    rng = np.random.default_rng(7)
    for _ in range(200):
        x = rng.normal(size=int(rng.integers(1, 9))) * 10.0 ** rng.integers(-3, 4)
        (s, out), (s0, out0) = kernel(x), plain(x)
        assert s == s0 and np.array_equal(out, out0)
    lib = helper.overloads[helper.signatures[0]].library
    assert type(lib).__name__ == "LinkOnlyLibrary" and isinstance(lib, codegen.JITCodeLibrary)
    assert type(plain_helper.overloads[plain_helper.signatures[0]].library).__name__ != (
        "LinkOnlyLibrary"
    )
    assert helper.py_func in _jit._LINK_ONLY and type(helper._cache).__name__ == "NullCache"
    # The helper's error path (its environment, its exception) works inside the kernel.
    with pytest.raises(ZeroDivisionError):
        kernel(np.array([0.0, 1.0]))


def test_link_only_is_in_place_once_and_leaves_other_functions_alone():
    from numba.core import typed_passes

    assert _jit.link_only_helpers()
    run_pass = typed_passes.BaseNativeLowering.run_pass
    assert _jit.link_only_helpers() and typed_passes.BaseNativeLowering.run_pass is run_pass

    @numba.njit(cache=False, **_INNER)
    def not_ours(x):
        return x + 1.0

    @numba.njit(cache=False)
    def caller(x):
        return not_ours(x)

    assert caller(1.0) == 2.0
    lib = not_ours.overloads[not_ours.signatures[0]].library
    assert type(lib).__name__ != "LinkOnlyLibrary"


# --- _jit.compile_now -----------------------------------------------------------------------


def test_an_interrupted_compile_leaves_no_compiling_process_behind(tmp_path, monkeypatch):
    """compile_now's child starts a second compiling process (warm_up(processes=2)); Ctrl-C
    while the caller waits ends both (a real one was left running at 88 % CPU)."""
    import os
    import signal
    import sys
    import time

    pidfile = tmp_path / "grandchild.pid"
    code = (
        "import subprocess, sys, time\n"
        "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
        f"open({str(pidfile)!r}, 'w').write(str(p.pid))\n"
        "time.sleep(60)\n"
    )
    monkeypatch.setattr(_jit, "SETTING", "1")
    monkeypatch.setattr(_jit, "cache_ready", lambda: False)
    monkeypatch.setattr(_jit, "_warm_up_command", lambda processes=1: [sys.executable, "-c", code])

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGALRM, interrupt)
    try:
        signal.setitimer(signal.ITIMER_REAL, 3.0)
        with pytest.raises(KeyboardInterrupt):
            _jit.compile_now()
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    pid = int(pidfile.read_text())
    for _ in range(50):  # killed with its group; give the kernel a moment to reap it
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        with open(f"/proc/{pid}/stat") as f:
            if f.read().split(")")[-1].split()[0] == "Z":  # a zombie: dead, not yet reaped
                break
        time.sleep(0.1)
    else:
        os.kill(pid, signal.SIGKILL)
        pytest.fail("the second compiling process was left running")
