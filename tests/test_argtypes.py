"""The command-line number parsers and output checks of ``jaxuvms.argtypes``: any text gives
either a finite number in the stated range or one ArgumentTypeError that states the range."""

import argparse
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxuvms import argtypes
from jaxuvms.argtypes import UsageError, check_memory, number, writable_folder

# (low, high, low_open, high_open, integer, the range as the message states it)
RANGES = [
    (0, 3600, True, False, False, "in (0, 3600] s"),
    (1e-5, 0.05, False, False, False, "in [1e-05, 0.05] s"),
    (0, 1, False, True, False, "in [0, 1) s"),
    (-10, 10, True, True, False, "in (-10, 10) s"),
    (0, None, True, False, False, "> 0 s"),
    (None, 5, False, False, False, "<= 5 s"),
    (None, None, False, False, False, "finite s"),
    (1, 1_000_000, False, False, True, "in [1, 1000000] s"),
    (0, 2**32 - 1, False, False, True, "in [0, 4294967295] s"),
    (0, 0.1 + 0.2, False, False, False, "in [0, 0.30000000000000004] s"),  # stated exactly
]


def _parser(spec):
    low, high, low_open, high_open, integer, _ = spec
    return number(low, high, low_open=low_open, high_open=high_open, integer=integer, unit="s")


def _inside(spec, value):
    low, high, low_open, high_open, _, _ = spec
    return ((low is None or (value > low if low_open else value >= low))
            and (high is None or (value < high if high_open else value <= high)))


def _check(spec, text):
    parse = _parser(spec)
    try:
        value = parse(text)
    except argparse.ArgumentTypeError as exc:
        message = str(exc)
        assert spec[-1] in message and "\n" not in message, message
        assert message.startswith("must be "), message
        return None
    assert isinstance(value, int if spec[4] else float)
    assert math.isfinite(value) and _inside(spec, value), (text, value)
    return value


text_like_numbers = st.one_of(
    st.text(max_size=30),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers().map(str),
    st.integers(min_value=-(10**500), max_value=10**500).map(str),
    st.sampled_from(["inf", "-inf", "nan", "NaN", "1e309", "-0", "0x10", "1_000", " 7 ", "",
                     "1e-400", "3600.0000000000005", "4294967296"]),
)


@settings(max_examples=300, deadline=None)
@given(spec=st.sampled_from(RANGES), text=text_like_numbers)
def test_any_text_is_a_finite_in_range_number_or_a_message_stating_the_range(spec, text):
    _check(spec, text)


@settings(max_examples=200, deadline=None)
@given(spec=st.sampled_from([r for r in RANGES if not r[4]]),
       value=st.floats(allow_nan=False, allow_infinity=False))
def test_a_finite_float_is_accepted_exactly_when_it_is_in_range(spec, value):
    assert (_check(spec, repr(value)) is not None) == _inside(spec, value)


@settings(max_examples=200, deadline=None)
@given(spec=st.sampled_from([r for r in RANGES if r[4]]), value=st.integers())
def test_an_integer_is_accepted_exactly_when_it_is_in_range(spec, value):
    assert (_check(spec, str(value)) is not None) == _inside(spec, value)


@pytest.mark.parametrize("spec", [r for r in RANGES if r[0] is not None or r[1] is not None])
def test_boundaries_are_open_or_closed_exactly(spec):
    low, high, low_open, high_open, integer, _ = spec
    parse = _parser(spec)
    for bound, is_open, outward in ((low, low_open, -math.inf), (high, high_open, math.inf)):
        if bound is None:
            continue
        if is_open:
            with pytest.raises(argparse.ArgumentTypeError):
                parse(repr(bound) if not integer else str(bound))
        else:
            assert parse(str(bound) if integer else repr(float(bound))) == bound
        beyond = bound + (1 if outward > 0 else -1) if integer else math.nextafter(bound, outward)
        with pytest.raises(argparse.ArgumentTypeError):
            parse(str(beyond) if integer else repr(beyond))
        if not integer:  # and just inside an open bound is accepted
            inside = math.nextafter(float(bound), -outward)
            assert parse(repr(inside)) == inside


def test_the_messages_name_what_was_given():
    parse = number(0, 3600, low_open=True, unit="s")
    for text, got in (("inf", "got inf"), ("nan", "got nan"), ("abc", "got 'abc'"),
                      ("-1", "got -1"), ("3601", "got 3601")):
        with pytest.raises(argparse.ArgumentTypeError, match=f"must be .*in \\(0, 3600\\] s, "
                                                            f"{got}$"):
            parse(text)
    with pytest.raises(argparse.ArgumentTypeError, match=r"got 111111111111\.\.\. \(400 digits\)"):
        number(0, 10, integer=True)("1" * 400)


def test_check_memory_states_both_sizes(monkeypatch):
    monkeypatch.setattr(argtypes, "memory_limit", lambda: 2**30)
    check_memory(2**30, "--members 1")  # at the limit: fine
    with pytest.raises(UsageError, match=r"^--members 9 needs ~1\.5 GiB of memory, more than "
                                         r"the 1 GiB allowed \(50% of this machine's memory\)$"):
        check_memory(1.5 * 2**30, "--members 9")


def test_memory_limit_is_half_the_machine_or_of_the_fallback(monkeypatch):
    pages = {"SC_PAGE_SIZE": 4096, "SC_PHYS_PAGES": 2**20}
    monkeypatch.setattr(argtypes.os, "sysconf", lambda name: pages[name])
    assert argtypes.memory_limit() == 2**31  # half of 4 GiB

    def unsupported(name):
        raise ValueError(name)

    monkeypatch.setattr(argtypes.os, "sysconf", unsupported)
    assert argtypes.memory_limit() == argtypes.FALLBACK_MEMORY // 2


def test_writable_folder_refuses_a_file_and_an_unwritable_place(tmp_path):
    taken = tmp_path / "taken"
    taken.write_text("")
    with pytest.raises(UsageError, match="^--out: .* exists and is not a folder$"):
        writable_folder(taken)
    with pytest.raises(UsageError, match="^--dir: cannot write to /proc/x"):
        writable_folder("/proc/x", option="--dir")
    made = writable_folder(tmp_path / "a" / "b")
    assert made.is_dir() and not list(made.iterdir())
