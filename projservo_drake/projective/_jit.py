"""The switch between the compiled kernels of the control loop and their numpy reference.

``PROJSERVO_JIT`` (environment, read once when this module is first imported):

- ``0``: the numpy / Python-float reference functions everywhere (numba is not imported);
- ``1``: the numba kernels of ``projective/_kernels.py`` and ``control/_kernels.py`` behind the
  same public functions (triangulation, the marker structure's fit, operators at Q, partition,
  visibility thresholds, fusion, directTWO's guard and joint velocity, the finishing stage's
  image gap, stacked image Jacobians and the pseudo-inverse law), each compiled in this process
  the first time it runs unless numba's cache holds it;
- ``auto`` (unset, the default): the kernels when numba's cache holds every one of them
  (:func:`cache_ready`); otherwise this process runs the reference, and
  :func:`compile_in_background` (started by ``run_scenario`` and the ``projservo`` command)
  fills the cache in a detached process, so that a first run on a fresh machine is not held up
  by compilation (about 30 s of one core for all kernels) and the runs after it are fast.

Both paths give the same results to rounding and the same statuses
(tests/projective/test_kernels.py, tests/control/test_kernels.py).

numba caches compiled kernels on disk (``NUMBA_CACHE_DIR``, default ``__pycache__`` beside the
sources); loading them costs well under a second per process (benchmarks/control_step.py
measures both).
"""

import os
from contextlib import contextmanager

import numpy as np

#: ``PROJSERVO_JIT`` as read at import: "0", "1" or "auto".
SETTING = {"0": "0", "false": "0", "off": "0", "1": "1", "true": "1", "on": "1"}.get(
    os.environ.get("PROJSERVO_JIT", "auto").strip().lower(), "auto"
)

#: True when the public functions run the compiled kernels (decided at the end of this module).
ENABLED = SETTING != "0"


@contextmanager
def reference_path():
    """Within the block the public functions run their numpy references, as with
    ``PROJSERVO_JIT=0`` (for benchmarks that time both paths in one process, interleaved)."""
    global ENABLED
    saved, ENABLED = ENABLED, False
    try:
        yield
    finally:
        ENABLED = saved


def kernel(**options):
    """``numba.njit(cache=True, **options)``: the decorator of every kernel.

    A helper (``no_cpython_wrapper``: called by kernels only) is compiled into LLVM IR for its
    callers to link and is neither code-generated on its own nor cached
    (:func:`link_only_helpers`)."""
    import numba

    fast_flag_equality()
    memoized_call_types()
    if options.get("no_cpython_wrapper") and link_only_helpers():
        jit = numba.njit(cache=False, **options)

        def helper(fn):
            _LINK_ONLY.add(fn)
            return jit(fn)

        return helper
    return numba.njit(cache=True, **options)


#: The Python functions of the helpers whose libraries are link-only (kernel()).
_LINK_ONLY: set = set()


def link_only_helpers() -> bool:
    """Helpers compiled for linking only (once a process; issue 18).

    numba finalizes every function it compiles: it optimizes the function's LLVM module, then
    generates its machine code. A helper's machine code is never run: every kernel that calls
    it links the helper's optimized IR into its own module and generates code for the whole
    (which is what runs, and what the kernel's cache entry holds). The helpers of this package
    (:data:`_LINK_ONLY`) therefore get a library that stops after the optimization (only its
    environment variable goes to the execution engine, where numba sets it), and are not
    cached (a cache entry needs the machine code): about 4 % of a cold compile, paired runs.
    The IR a kernel links is then the helper's optimized IR as it is; numba would link it as
    the code generator left it after its own pass over it (address sinking, which changes no
    arithmetic). The results are the same bit for bit: tests/projective/test_jit_flags.py
    compares the two on random inputs, and roll180's logs on both arm kinds did not change.
    Other numba functions of the process are compiled as numba does. Returns whether this is
    in place (False, and nothing changed, if numba has not the expected form)."""
    from numba.core import codegen, typed_passes

    lowering = typed_passes.BaseNativeLowering
    if getattr(lowering.run_pass, "_projservo_link_only", False):
        return True
    library = getattr(codegen, "JITCodeLibrary", None)
    needed = ("_finalize_final_module", "_finalize_dynamic_globals", "_verify_declare_only_symbols")
    if library is None or not all(callable(getattr(library, n, None)) for n in needed):
        return False

    import llvmlite.binding as ll

    class LinkOnlyLibrary(library):
        """A JITCodeLibrary whose final module is optimized and verified, and not added to the
        execution engine: only its environment variables are (numba sets the function's
        environment there, and the kernels that link it refer to it), as numba declares them."""

        def _finalize_final_module(self):
            self._finalize_dynamic_globals()
            self._verify_declare_only_symbols()
            env = [
                f'@"{gv.name}" = common local_unnamed_addr global ptr null'
                for gv in self._final_module.global_variables
                if gv.name.startswith("_ZN08NumbaEnv") and not gv.is_declaration
            ]
            if env:
                module = ll.parse_assembly("\n".join(env))
                module.triple = self._final_module.triple
                module.data_layout = self._final_module.data_layout
                self._codegen._add_module(module)
                self._codegen._engine.finalize_object()
            self._finalized = True

    numba_run_pass = lowering.run_pass

    def run_pass(self, state):
        if state.library is None and state.func_id.func in _LINK_ONLY:
            lib = state.targetctx.codegen().create_library(state.func_id.func_qualname)
            if type(lib) is library:  # (the CPU target's; any other is left as it is)
                lib.__class__ = LinkOnlyLibrary
                state.library = lib
        return numba_run_pass(self, state)

    run_pass._projservo_link_only = True
    run_pass.numba_run_pass = numba_run_pass
    lowering.run_pass = run_pass
    return True


def fast_flag_equality() -> bool:
    """An exact shortcut in front of the equality of numba's compile flags (once a process).

    numba hashes its flags (``numba.core.targetconfig.TargetConfig``) by their option names
    only, so every hit in its caches of typing templates, keyed by the flags, compares the
    flags, and numba's ``__eq__`` builds both full dicts of every option through their
    properties: 2-8 % of a cold compile of the kernels in paired runs (issue 18). An option
    not set on a flag holds its class's default (numba's generated getter), so two flags of one
    plain class differ only in the options set on one of them: this compares those alone, with
    the identity test a dict comparison makes. Flags of different classes, or of a class whose
    options or ``values`` are its own, go to numba's ``__eq__``. The result is numba's in every
    case (tests/projective/test_jit_flags.py), for the flags of every numba user of the
    process. Returns whether the shortcut is in place (False, and nothing changed, if numba's
    class has not the expected form)."""
    from numba.core import targetconfig

    cls = targetconfig.TargetConfig
    if getattr(cls.__eq__, "_projservo_shortcut", False):
        return True
    numba_eq, numba_values = cls.__eq__, cls.values
    if "_values" not in getattr(cls, "__slots__", ()) or not callable(numba_values):
        return False
    plain = {}  # class -> {option name: default} when its getters are numba's, else None

    def defaults(kind):
        d = plain.get(kind, False)
        if d is False:
            d = {}
            for name, option in kind.options.items():
                getter = getattr(getattr(kind, name, None), "fget", None)
                if not getattr(getter, "__qualname__", "").endswith("make_prop.<locals>.getter"):
                    d = None
                    break
                d[name] = option.default
            if kind.values is not numba_values:
                d = None
            plain[kind] = d
        return d

    missing = object()

    def __eq__(self, other):
        if self is other:
            return True
        kind = type(self)
        if kind is type(other):
            d = defaults(kind)
            if d is not None:
                mine, theirs = self._values, other._values
                if mine == theirs:
                    return True
                for name in mine.keys() | theirs.keys():
                    a, b = mine.get(name, missing), theirs.get(name, missing)
                    a = d[name] if a is missing else a
                    b = d[name] if b is missing else b
                    if a is not b and not a == b:
                        return False
                return True
        return numba_eq(self, other)

    __eq__._projservo_shortcut = True
    __eq__.numba_eq = numba_eq
    cls.__eq__ = __eq__
    return True


def memoized_call_types() -> bool:
    """A memo in front of numba's resolution of a builtin function's call type (once a process).

    numba types every operation of a kernel (``a[i, j]``, ``x * y``, ``np.empty(n)``) by asking
    the operation's function type (``numba.core.types.BaseFunction.get_call_type``) for the
    signature that fits the argument types. That tries the function's typing templates one by
    one (seven that do not apply before the array subscript's), with literal and non-literal
    arguments, each behind its own cache, and lowering asks once more: about 9 000 questions
    with about 500 distinct answers per cold compile of the kernels, 8-10 % of its time
    (issue 18, paired runs). The memo keeps each answer under the question numba's template
    caches are keyed by: the function type, the typing context, the argument types and the
    compile flags in force (``ConfigStack``), with numba's one side effect, the implementation
    that lowering then looks up (``_impl_keys``: an ``@overload``'s is compiled per set of flags,
    and the last question asked decides which one a kernel links); keyword arguments,
    unhashable arguments and failures go to numba every time. A function that gains a template
    (a new ``@overload``) is a new function type, hence new questions. The answer is numba's
    (tests/projective/test_jit_flags.py), for every numba user of the process. Returns whether
    the memo is in place (False, and nothing changed, if numba has not the expected form)."""
    from numba.core import targetconfig
    from numba.core.types import functions

    cls = functions.BaseFunction
    if getattr(cls.get_call_type, "_projservo_memo", None) is not None:
        return True
    top = getattr(getattr(targetconfig, "ConfigStack", None), "top_or_none", None)
    if top is None or "get_call_type" not in vars(cls):
        return False
    numba_get_call_type = cls.get_call_type
    memo = {}

    def get_call_type(self, context, args, kws):
        if kws:
            return numba_get_call_type(self, context, args, kws)
        key = (self, context, args, top())
        try:
            hit = memo.get(key)
        except TypeError:  # an argument type that cannot be hashed
            return numba_get_call_type(self, context, args, kws)
        if hit is not None:
            sig, impl = hit
            # numba's side effect, which lowering reads: the implementation for these
            # argument types (an @overload's is the one compiled under these flags)
            self._impl_keys[sig.args] = impl
            return sig
        sig = numba_get_call_type(self, context, args, kws)
        if sig is not None and sig.args in self._impl_keys:
            memo[key] = (sig, self._impl_keys[sig.args])
        return sig

    get_call_type._projservo_memo = memo
    get_call_type.numba_get_call_type = numba_get_call_type
    cls.get_call_type = get_call_type
    return True


def c64(x) -> np.ndarray:
    """x as a writable C-contiguous float64 array (no copy when it is one already).

    numba compiles a kernel anew for every distinct argument type, and an array's type holds
    its dtype, layout and whether it is read-only: the kernels are compiled (and warmed up) for
    this one type, so that a caller's read-only or Fortran-ordered array is not a second
    compile in the middle of a run."""
    a = np.ascontiguousarray(x, dtype=np.float64)
    return a if a.flags.writeable else a.copy()


def mask(x) -> np.ndarray:
    """x as a writable C-contiguous bool array (no copy when it is one already), as :func:`c64`."""
    a = np.ascontiguousarray(x, dtype=bool)
    return a if a.flags.writeable else a.copy()


def _kernel_sources() -> list:
    """The two kernel modules' files (read, not imported: this module sits below both)."""
    from pathlib import Path

    here = Path(__file__).resolve().parent
    return [here / "_kernels.py", here.parent / "control" / "_kernels.py"]


def _stamp_paths() -> list:
    """Where the "every kernel is cached" stamp may be: beside numba's cache (NUMBA_CACHE_DIR, or
    ``__pycache__`` beside this file), then the user's cache folder (read-only installs). The
    name holds a hash of the kernels' sources, their paths and the Python and numba versions,
    so an edit, another copy of the package or an upgrade makes it stale."""
    import hashlib
    import sys
    from pathlib import Path

    h = hashlib.sha1(f"{sys.version_info[:2]}".encode())
    try:
        from importlib.metadata import version

        h.update(version("numba").encode())
    except Exception:  # noqa: BLE001  (no numba: no stamp can match)
        h.update(b"no numba")
    for f in _kernel_sources():
        # numba's cache folder is keyed by the source's path too: a stamp of another copy of the
        # package (the same sources elsewhere) says nothing about this one's kernels
        h.update(str(f).encode())
        try:
            h.update(f.read_bytes())
        except OSError:
            h.update(b"missing")
    name = f"projservo_kernels_{h.hexdigest()[:16]}.ready"
    base = os.environ.get("NUMBA_CACHE_DIR")
    first = Path(base) if base else Path(__file__).resolve().parent / "__pycache__"
    user = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "projservo_drake"
    return [first / name, user / name]


def cache_ready() -> bool:
    """Whether numba's cache was filled with every kernel of this source (the stamp that
    control/kernels_warm_up.py writes once it has checked numba's index of each kernel)."""
    return any(p.exists() for p in _stamp_paths())


def mark_cache_ready() -> None:
    """Writes the stamp of :func:`cache_ready` (first writable place)."""
    for p in _stamp_paths():
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text("every kernel compiled into numba's cache\n")
            return
        except OSError:
            continue


def _warm_up_command(processes: int = 1) -> list:
    code = f"from projservo_drake.control.kernels_warm_up import warm_up; warm_up({processes})"
    return child_command(code)


def child_command(code: str) -> list:
    """``python -c code`` that imports this copy of the package: its root first on sys.path,
    before the working directory that ``-c`` puts there (another checkout in the working
    directory would otherwise compile its own kernels, into another cache folder)."""
    import sys
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[2])
    return [sys.executable, "-c", f"import sys; sys.path.insert(0, {root!r}); {code}"]


def _child_env() -> dict:
    """This process's environment for a child that compiles kernels: this package first on
    PYTHONPATH, ``PROJSERVO_JIT=1``, and numba's error messages not highlighted (when colorama
    is installed numba marks up the message of every typing template it tries, each through
    colorama's wrapping of stdout and stderr: about 2 % of a cold compile, for text nobody
    reads)."""
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[2])
    path = os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))
    env = dict(os.environ, PYTHONPATH=path, PROJSERVO_JIT="1")
    env.setdefault("NUMBA_DISABLE_ERROR_MESSAGE_HIGHLIGHTING", "1")
    return env


def _lock_path() -> str:
    import hashlib
    import tempfile

    where = f"{os.environ.get('NUMBA_CACHE_DIR', '')}|{__file__}"
    key = hashlib.sha1(where.encode()).hexdigest()[:16]
    return os.path.join(tempfile.gettempdir(), f"projservo_jit_compile_{key}.lock")


def compile_in_background():
    """Start one detached process that compiles every kernel into numba's cache, unless the
    setting is not ``auto``, the kernels are in use already, or another such process started
    in the last 10 minutes (a lock file). On a machine with two cores or more it compiles the
    partition's kernel in a second process alongside (``warm_up(processes=2)``: about half the
    wall time). Returns the Popen, or None."""
    import subprocess
    import time

    if SETTING != "auto" or ENABLED:
        return None
    lock = _lock_path()
    try:
        if time.time() - os.path.getmtime(lock) < 600:
            return None
    except OSError:
        pass
    try:
        with open(lock, "w") as f:
            f.write(str(os.getpid()))
        return subprocess.Popen(
            _warm_up_command(processes=2 if (os.cpu_count() or 1) >= 2 else 1),
            env=_child_env(),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
    except OSError:
        return None


def compile_now() -> bool:
    """Compile every kernel into numba's cache in a child process and wait (for a sweep's or a
    benchmark's parent before it starts workers: they then all load the cache). Returns
    whether the cache is ready afterwards; nothing to do with ``PROJSERVO_JIT=0``."""
    import subprocess

    if SETTING == "0":
        return False
    if cache_ready():
        return True
    # Two processes side by side (the caller waits: about half the wall time on two cores),
    # in a process group of their own, ended with the caller's wait: Ctrl-C or SIGTERM here
    # must not leave the second compiling process behind (it is the first one's child).
    import os
    import signal

    proc = subprocess.Popen(_warm_up_command(processes=2), env=_child_env(), start_new_session=True)
    try:
        proc.wait()
    except BaseException:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except OSError:
            pass
        proc.wait()
        raise
    return cache_ready()


if SETTING == "auto":
    ENABLED = cache_ready()
