"""Every numeric option of the CLI has an allowed range: a value outside it exits 2 before
anything runs, with a message that names the option and the bound (hypothesis draws the
values); a value inside it is accepted."""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from typing import Annotated, Any, get_args, get_origin, get_type_hints

import pytest
import typer
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.models import OptionInfo
from typer.testing import CliRunner

from service.cli.app import app

# per numeric option: the arguments the command needs besides it, and its allowed range
# (min, max; None: unbounded); a numeric option missing here fails the first test
EXPECTED = {
    ("run", "--num-cpus"): (["x.yaml"], 1, None),
    ("resume", "--num-cpus"): (["x"], 1, None),
    ("ui", "--port"): ([], 1, 65535),
    ("plan", "--cpus"): (["x.yaml"], 1, None),
    ("calibrate", "--transitions"): (["m.zip", "--env", "CartPole-v1", "--out", "o"], 10, None),
    ("calibrate", "--seed"): (["m.zip", "--env", "CartPole-v1", "--out", "o"], 0, None),
    ("calibrate", "--gamma"): (
        ["q.pt", "--factory", "m:f", "--env", "CartPole-v1", "--out", "o"],
        0.0,
        1.0,
    ),  # fmt: skip  # 0 itself: refused by the torch source
    ("query", "--timeout"): (["SELECT 1"], 0.001, None),
    ("query", "--max-rows"): (["SELECT 1"], 1, None),
}
FUZZ = settings(max_examples=int(os.environ.get("CCALIB_FUZZ_EXAMPLES", 50)), deadline=None)


def _commands(group: typer.Typer, prefix: tuple[str, ...] = ()) -> Iterator[tuple[str, Any]]:
    for info in group.registered_commands:
        name = info.name or info.callback.__name__.replace("_", "-")
        yield " ".join((*prefix, name)), info.callback
    for sub in group.registered_groups:
        yield from _commands(sub.typer_instance, (*prefix, sub.name))


def numeric_options() -> dict[tuple[str, str], OptionInfo]:
    """(command, --flag) -> its typer OptionInfo, for every int or float option."""
    found = {}
    for command, callback in _commands(app):
        for param, hint in get_type_hints(callback, include_extras=True).items():
            if get_origin(hint) is not Annotated:
                continue
            base, *meta = get_args(hint)
            option = next((m for m in meta if isinstance(m, OptionInfo)), None)
            types = set(get_args(base)) - {type(None)} or {base}
            if option is None or not types <= {int, float}:
                continue
            decls = [d for d in option.param_decls or () if d.startswith("--")]
            flag = decls[0] if decls else "--" + param.replace("_", "-")
            found[(command, flag)] = option
    return found


def test_every_numeric_option_has_its_range() -> None:
    found = numeric_options()
    assert set(found) == set(EXPECTED)
    for key, option in found.items():
        _, low, high = EXPECTED[key]
        assert (option.min, option.max) == (low, high), key


def _invoke(command: str, flag: str, value: float) -> tuple[int, str]:
    args, _, _ = EXPECTED[(command, flag)]
    result = CliRunner().invoke(app, [*command.split(), *args, flag, str(value)])
    # the message as one line: without the error panel's frame and line breaks
    return result.exit_code, re.sub(r"[\s│╭╮╰╯─]+", " ", result.output)


def _numbers(low: float, high: float, below: bool = False) -> st.SearchStrategy[float]:
    """ints in [low, high], or finite floats when either end is a float (``below``: the floats
    under ``high``, the numbers outside a range that starts there)."""
    if isinstance(low, float) or isinstance(high, float):
        return st.floats(low, high, allow_nan=False, allow_infinity=False, exclude_max=below)
    return st.integers(int(low), int(high))


def _outside(low: float, high: float | None) -> st.SearchStrategy[tuple[float, str]]:
    step = 0 if isinstance(low, float) else 1
    below = _numbers(low - 10**9, low - step, below=step == 0).map(
        lambda v: (v, f"greater than or equal to {low:g}")
    )
    if high is None:
        return below
    above = (
        st.floats(high, high + 10**9, allow_nan=False, exclude_min=True)
        if isinstance(high, float)
        else _numbers(high + step, high + 10**9)
    ).map(lambda v: (v, f"less than or equal to {high:g}"))
    return below | above


@pytest.mark.parametrize("key", sorted(EXPECTED), ids=" ".join)
def test_a_value_outside_the_range_exits_2_naming_the_option_and_the_bound(
    key: tuple[str, str],
) -> None:
    command, flag = key
    _, low, high = EXPECTED[key]

    @FUZZ
    @given(_outside(low, high))
    def check(case: tuple[float, str]) -> None:
        value, bound = case
        code, said = _invoke(command, flag, value)
        assert code == 2, said
        assert f"Invalid value for '{flag}'" in said and bound in said, said

    check()
    for value in (0, -1):  # the cases this test was written for: `--num-cpus 0`, negatives
        if value < low:
            code, said = _invoke(command, flag, value)
            assert code == 2 and f"Invalid value for '{flag}'" in said, said


@pytest.mark.parametrize("key", sorted(EXPECTED), ids=" ".join)
def test_a_value_inside_the_range_is_accepted(key: tuple[str, str]) -> None:
    """Parsed only (the command's context is made, the command is not run)."""
    command, flag = key
    args, low, high = EXPECTED[key]
    click_command = typer.main.get_command(app)
    for part in command.split():
        click_command = click_command.commands[part]  # type: ignore[attr-defined]

    @FUZZ
    @given(_numbers(low, high if high is not None else low + 10**6))
    def check(value: float) -> None:
        ctx = click_command.make_context(command, [*args, flag, str(value)])
        assert value in ctx.params.values()

    check()
