"""Every input parser, fuzzed (issue 12): any generated input gives a parsed value or the
project's one-line input error, never another exception.

The strategies and properties live in parser_strategies.py, shared with the long run
(`python benchmarks/parser_fuzz.py`, 10,000 examples per parser). Here each parser gets a
CI-sized run (the `parser-properties` profile; SWEEPLOC_PARSER_EXAMPLES changes the count).

Bugs the properties found and the package has not fixed yet are listed in
`parser_strategies.KNOWN_BUGS` (none today): the property runs here leave their inputs out,
and each bug's reproducers run below as strict xfails, so a fix turns them into failures that
ask to move the entry to FIXED_BUGS, whose reproducers run as regression tests.
"""

import os
import time
import warnings

import parser_strategies as ps
import pytest
from hypothesis import HealthCheck, assume, given, settings

from sweeploc_cli.errors import InputError

settings.register_profile(
    "parser-properties",
    parent=settings.get_profile("sweeploc"),  # conftest.py: derandomized, no deadline
    max_examples=int(os.environ.get("SWEEPLOC_PARSER_EXAMPLES", "100")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
PROFILE = settings.get_profile("parser-properties")
# Parsers whose CI run must see both outcomes: some inputs parsed, some refused (else the
# strategy never gets past the first check, or never tries a bad value).
BOTH_OUTCOMES = {
    "site.json",
    "compass simple",
    "compass sensorlogger-compass",
    "compass sensorlogger-orientation",
    "OBS.json",
    "dataset.json",
    "truth.json (query)",
    "truth.json (clip)",
    "--stage/--set",
    "--variant",
    "--at",
    "--prior",
    "cli validate-site",
}


# One well-formed input per compass format: the damaged logs the strategy draws parse only
# rarely (in one run of the whole suite none of 100 Sensor Logger compass logs did).
VALID_EXAMPLES = {
    "compass simple": (b"t_s,heading_deg\n0,10\n0.02,11\n", 0.0),
    "compass sensorlogger-compass": (
        b"time,seconds_elapsed,magneticBearing\n1,0,10\n2,0.02,11\n",
        0.0,
    ),
    "compass sensorlogger-orientation": (
        b"time,seconds_elapsed,qz,qy,qx,qw,roll,pitch,yaw\n1,0,0,0,0.7071,0.7071,0,0,0\n"
        b"2,0.02,0,0,0.7071,0.7071,0,0,0\n",
        0.0,
    ),
}


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    return ps.Workspace(tmp_path_factory.mktemp("parser-properties"))


def _param(prop: ps.ParserProperty):
    bug = ps.UNFILTERABLE.get(prop.name)
    marks = [pytest.mark.xfail(strict=True, reason=f"known bug {bug}")] if bug else []
    return pytest.param(prop, id=prop.name, marks=marks)


@pytest.mark.parametrize("prop", [_param(p) for p in ps.PROPERTIES + ps.CLI_PROPERTIES])
def test_a_parser_parses_or_gives_one_input_error(prop, workspace):
    outcomes = set()

    @PROFILE
    @given(prop.strategy)
    def property_holds(example):
        assume(not ps.known_bug_input(prop.name, example))
        outcomes.add(ps.check(prop, example, workspace))

    property_holds()
    if prop.name in VALID_EXAMPLES:  # a good input must parse whatever the draw found
        outcomes.add(ps.check(prop, VALID_EXAMPLES[prop.name], workspace))
    if prop.name in BOTH_OUTCOMES:
        assert outcomes == {"parsed", "refused"}, f"{prop.name}: only {outcomes}"


def _reproducer(bug: ps.KnownBug, n: int, parser: str, example, raises):
    reason = f"BUG {bug.name} ({parser}): {bug.summary}"
    mark = pytest.mark.xfail(strict=True, raises=raises, reason=reason)
    return pytest.param(parser, example, marks=mark, id=f"{bug.name}-{n}-{parser}")


@pytest.mark.parametrize(
    "parser, example",
    [
        _reproducer(bug, n, *case)
        for bug in ps.KNOWN_BUGS
        for n, case in enumerate(bug.reproducers, 1)
    ],
)
def test_known_bug_reproducer(parser, example, workspace):
    """Each known bug's input: it fails today (xfail). Once the package is fixed this XPASSes
    (a failure, being strict): delete the bug from parser_strategies.KNOWN_BUGS."""
    ps.check(ps.BY_NAME[parser], example, workspace)


@pytest.mark.parametrize(
    "parser, example",
    [
        pytest.param(parser, example, id=f"{bug.name}-{n}-{parser}")
        for bug in ps.FIXED_BUGS
        for n, (parser, example, _) in enumerate(bug.reproducers, 1)
    ],
)
def test_a_fixed_bug_stays_fixed(parser, example, workspace):
    """The inputs of the bugs the properties found: each now parses or is refused cleanly."""
    assert ps.check(ps.BY_NAME[parser], example, workspace) in ("parsed", "refused")


def test_the_known_bug_filters_match_their_reproducers():
    for bug in ps.KNOWN_BUGS:
        for parser, example, _ in bug.reproducers:
            assert ps.known_bug_input(parser, example) or parser in ps.UNFILTERABLE, bug.name


def test_a_hang_a_warning_and_a_two_line_error_are_failures(workspace, monkeypatch):
    def two_lines(example, ws):
        raise InputError("first\nsecond")

    def slow(example, ws):
        time.sleep(5)

    def noisy(example, ws):
        warnings.warn("overflow encountered", RuntimeWarning, stacklevel=1)

    monkeypatch.setattr(ps, "TIME_LIMIT_S", 0.2)
    for run, failure in ((slow, ps.ParserHang), (noisy, RuntimeWarning)):
        with pytest.raises(failure):
            ps.check(ps.ParserProperty(run.__name__, None, run), None, workspace)
    with pytest.raises(ps.BadErrorMessage):
        ps.check(ps.ParserProperty("two lines", None, two_lines), None, workspace)
