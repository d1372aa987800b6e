"""Diagram extensions named in a scenario: ``extend: [package.module:function, ...]``.

A scenario's ``extend`` lists import paths of callbacks ``function(builder, loop)``, called in
order when the closed loop is built, before the ``extend=`` callback of
:func:`projservo_drake.diagram.build_closed_loop` and before ``DiagramBuilder.Build``: a sensor
model, a filter, a disturbance or a logger of one's own. Because they are part of the scenario,
they reach every process that runs it (``projservo run``, ``benchmark``, each run and worker of
a sweep, Dask workers), as a plugin law's ``controller.name`` does; the module must be
importable there (its folder on ``sys.path``, or ``PYTHONPATH``: a sweep's processes get the
folders the parent imports from).

No Drake import here (the callbacks receive Drake's builder; this module only finds them).
"""

import inspect

from projservo_drake.errors import ScenarioError, drake_failure


def load_extension(path, where: str):
    """The callback ``path`` names (``package.module:function``); ScenarioError naming
    ``where`` (``extend[0]``) when it is malformed, cannot be imported or is not a callable
    of two arguments (builder, loop)."""
    from projservo_drake.laws import import_target, is_import_path

    if not isinstance(path, str) or not is_import_path(path):
        raise ScenarioError(
            f"{where}: expected an import path package.module:function, got {path!r}"
        )
    obj = import_target(path, where=where, what="the extension")
    check_callback(obj, where, path)
    return obj


def check_callback(obj, where: str, label: str) -> None:
    """ScenarioError naming ``where`` unless ``obj`` is a callable of two arguments."""
    if not callable(obj):
        raise ScenarioError(f"{where}: {label} is not callable ({type(obj).__name__})")
    try:
        inspect.signature(obj).bind(None, None)
    except TypeError:
        raise ScenarioError(f"{where}: {label} must take two arguments (builder, loop)") from None
    except ValueError:  # no signature to read (a builtin): let the call tell
        pass


def load_extensions(paths) -> list:
    """[(where, path, callback)] of a scenario's ``extend`` list, each checked."""
    return [(f"extend[{i}]", p, load_extension(p, f"extend[{i}]")) for i, p in enumerate(paths)]


def apply_extensions(paths, builder, loop) -> None:
    """Calls each callback of ``paths`` with (builder, loop); an exception a callback raises
    is a ScenarioError naming it (the run's results are written as for any user error; the
    traceback with ``PROJSERVO_DEBUG=1``)."""

    for where, path, f in load_extensions(paths):
        call_extension(f, builder, loop, where, path)


def call_extension(f, builder, loop, where: str, label: str) -> None:
    """``f(builder, loop)``; what it raises is a ScenarioError naming ``where`` and ``label``,
    Drake's failed assertions too (a ``SystemExit`` whose code is Drake's message: an input
    wired twice, a port of the wrong size), so that the Python API gets an exception, not the
    end of the process."""
    import os
    import sys
    import traceback

    try:
        f(builder, loop)
    except ScenarioError:
        raise
    except SystemExit as e:
        if not isinstance(e.code, str):  # the callback's own sys.exit(n): as it asked
            raise
        why = drake_failure(e.code)
        raise ScenarioError(f"{where}: {label}: Drake refused it: {why}") from None
    except Exception as e:  # noqa: BLE001  (the user's callback: one line, not a traceback)
        if os.environ.get("PROJSERVO_DEBUG"):
            traceback.print_exception(e, file=sys.stderr)
        msg = str(e).splitlines()[0] if str(e) else ""
        raise ScenarioError(f"{where}: {label} raised {type(e).__name__}: {msg}") from None
