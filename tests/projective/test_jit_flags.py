"""_jit.fast_flag_equality: the shortcut in front of numba's flag equality gives numba's result.

numba's own ``TargetConfig.__eq__`` (kept on the shortcut as ``numba_eq``) is the reference:
random pairs of compile flags, with options set to their defaults explicitly, to equal values
that are other objects, and to different values, must compare as numba compares them.
"""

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
