"""The calibrator registry: names -> classes, one default per parameter, params and files
round trips, and the checks' errors (ParamError naming the parameter, value and allowed)."""

from __future__ import annotations

import inspect
import json
import typing

import numpy as np
import pytest
from calibration_synth import mlp_q, random_transitions

from ccalib.calibration import CCNN, AdaptiveCCDisc, CCDisc, ParamError
from ccalib.calibration.checks import check_choice, check_float, check_int, check_quantiles
from ccalib.calibration.choices import DISCRETISER_KINDS, INDEXES
from ccalib.calibration.discretise import DISCRETISERS
from ccalib.calibration.io import META_NAME
from ccalib.calibration.registry import (
    METHOD_NAMES,
    METHODS,
    calibrator_errors,
    calibrator_from_files,
    calibrator_to_files,
    make_calibrator,
    method_of,
    method_params,
    option_names,
    searchable_params,
    spec_fields,
)

# (method, params) covering every class and discretiser
CONFIGS = [
    ("cc-disc", {"alpha": 0.1, "bins": 3, "min_calib": 20}),
    ("cc-disc", {"alpha": 0.1, "bins": 3, "min_calib": 10, "discretiser": "tile", "n_tilings": 3}),
    ("cc-disc", {"alpha": 0.1, "min_calib": 10, "discretiser": "tree", "min_samples_leaf": 30}),
    ("cc-disc", {"alpha": 0.1, "bins": 3, "min_calib": 20, "adaptive": True, "eta": 0.05}),
    ("cc-disc", {"quantiles": [0.05, 0.95], "score": "unsigned", "target": "mc"}),
    ("cc-nn", {"alpha": 0.1, "k": 10}),
    ("cc-nn", {"alpha": 0.1, "k": 10, "action_as_feature": True, "index": "brute"}),
    ("cc-nn", {"k": 10, "quantile": "reference", "sparse_actions": "raise"}),
]
# what service/sweep.py searched before the registry (SEARCH_PARAMS): kinds must not change
OLD_SEARCH = {
    "cc-disc": {
        "alpha": "float",
        "score": "str",
        "target": "str",
        "quantile": "str",
        "truncation_as_terminal": "bool",
        "bins": "int",
        "discretiser": "str",
        "min_calib": "int",
        "max_calib": "int",
    },
    "cc-nn": {
        "alpha": "float",
        "score": "str",
        "target": "str",
        "quantile": "str",
        "truncation_as_terminal": "bool",
        "k": "int",
        "max_distance_quantile": "float",
    },
}


def test_method_names_and_classes() -> None:
    assert METHOD_NAMES == ("cc-disc", "cc-nn")
    assert type(make_calibrator("cc-disc", {})) is CCDisc
    assert type(make_calibrator("cc-disc", {"adaptive": True})) is AdaptiveCCDisc
    assert type(make_calibrator("cc-disc", {"adaptive": False})) is CCDisc
    assert type(make_calibrator("cc-nn", {})) is CCNN


def test_method_params_are_the_constructor_signatures() -> None:
    for name in METHOD_NAMES:
        params = method_params(name)
        m = METHODS[name]
        for cls in (m.cls, *m.switches.values()):
            hints = typing.get_type_hints(cls.__init__)
            for p in inspect.signature(cls.__init__).parameters.values():
                if p.name == "self" or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                    continue
                assert params[p.name].default == p.default, (name, p.name)
                assert params[p.name].annotation == hints[p.name], (name, p.name)
        assert set(spec_fields(name)) | set(option_names(name)) == set(params)
        assert not set(spec_fields(name)) & set(option_names(name))
    disc = method_params("cc-disc")
    assert list(disc)[-2:] == ["adaptive", "eta"]
    assert disc["adaptive"] == (False, bool) and disc["eta"].default == 0.01
    assert method_params("cc-nn")["sparse_actions"].default == "fallback"  # one default
    assert "index" in option_names("cc-nn") and "n_tilings" in option_names("cc-disc")


def test_spec_fields_are_frozen() -> None:
    # a new parameter must be an option: these lists are part of every job's content key
    assert set(spec_fields("cc-disc")) == {
        "alpha", "bins", "quantiles", "min_calib", "max_calib", "discretiser", "score",
        "target", "quantile", "truncation_as_terminal", "adaptive",
    }  # fmt: skip
    assert set(spec_fields("cc-nn")) == {
        "alpha", "k", "max_distance_quantile", "score", "target", "quantile",
        "truncation_as_terminal", "action_as_feature", "sparse_actions",
    }  # fmt: skip


def test_searchable_params_keep_the_old_kinds() -> None:
    for name, old in OLD_SEARCH.items():
        found = searchable_params(name)
        assert {p: found[p] for p in old} == old
        assert set(found) <= set(spec_fields(name))
    assert "quantiles" not in searchable_params("cc-disc")  # a pair, not a scalar


# a choice that is valid only beside another parameter's value (checked in its own tests)
NEEDS = {("fallback_unmet", "abstain"): {"fallback": "auto"}}


def test_literal_parameters_accept_exactly_their_choices() -> None:
    for name in METHOD_NAMES:
        for p, (_, annotation) in method_params(name).items():
            if typing.get_origin(annotation) is not typing.Literal:
                continue
            for value in typing.get_args(annotation):
                params = {**NEEDS.get((p, value), {}), p: value}
                assert getattr(make_calibrator(name, params), p) == value
            with pytest.raises(ParamError) as info:
                make_calibrator(name, {p: "bogus"})
            assert info.value.param == p and "'bogus'" in str(info.value)
            assert repr(typing.get_args(annotation)[0]) in str(info.value)


def test_the_choice_tuples_match_the_implementations() -> None:
    assert set(DISCRETISERS) == set(DISCRETISER_KINDS)
    from ccalib.calibration import knn

    assert knn.INDEXES == INDEXES


@pytest.mark.parametrize(("name", "params"), CONFIGS)
def test_get_params_round_trips_through_the_constructor(name, params) -> None:
    cal = make_calibrator(name, params)
    got = cal.get_params()
    assert json.loads(json.dumps(got)) == got  # JSON-able: tuples became lists
    assert set(got) == set(type(cal).init_params())
    assert type(cal)(**got).get_params() == got
    again_name, again = method_of(cal)
    assert again_name == name
    rebuilt = make_calibrator(again_name, json.loads(json.dumps(again)))
    assert type(rebuilt) is type(cal) and rebuilt.get_params() == got
    for p, v in params.items():
        assert again[p] == v


def _fit(name, params):
    rng = np.random.default_rng(0)
    cal = make_calibrator(name, params)
    return cal.fit(random_transitions(600, 3, 2, rng), mlp_q(3, 2), 0.99)


@pytest.mark.parametrize(("name", "params"), CONFIGS)
def test_save_load_and_bytes_round_trip(tmp_path, name, params) -> None:
    cal = _fit(name, params)
    query = np.random.default_rng(1).standard_normal((200, 3)) * 1.5
    files = calibrator_to_files(cal)
    assert set(files) == {"arrays.npz", META_NAME}
    back = calibrator_from_files(files)
    cal.save(tmp_path / "c")
    loaded = type(cal).load(tmp_path / "c")
    for other in (back, loaded):
        assert type(other) is type(cal)
        assert other.get_params() == cal.get_params()
        for a, b in zip(
            cal.offsets_with_fallback(query), other.offsets_with_fallback(query), strict=True
        ):
            np.testing.assert_array_equal(a, b)


def test_bad_files_are_rejected() -> None:
    files = calibrator_to_files(_fit("cc-disc", {"alpha": 0.1, "bins": 3, "min_calib": 20}))
    with pytest.raises(ValueError, match="lack calibrator.json"):
        calibrator_from_files({"arrays.npz": files["arrays.npz"]})
    doc = json.loads(files[META_NAME])
    doc["class"] = "Pickle"
    with pytest.raises(ValueError, match="unknown class 'Pickle'; known: CCDisc"):
        calibrator_from_files({**files, META_NAME: json.dumps(doc).encode()})
    with pytest.raises(ValueError, match="not valid JSON"):
        calibrator_from_files({**files, META_NAME: b"{no"})
    with pytest.raises(ValueError, match="checksum"):
        calibrator_from_files({**files, "arrays.npz": files["arrays.npz"][:-10]})


def test_make_calibrator_errors() -> None:
    with pytest.raises(ParamError, match="unknown calibration method 'cc-foo'; allowed: 'cc-disc'"):
        make_calibrator("cc-foo", {})
    with pytest.raises(ParamError, match="unknown parameter 'colour' of cc-nn; allowed: alpha"):
        make_calibrator("cc-nn", {"colour": 1})
    with pytest.raises(ParamError, match="eta applies only with adaptive: true") as info:
        make_calibrator("cc-disc", {"eta": 0.1})
    assert info.value.param == "eta"
    with pytest.raises(ParamError, match="adaptive must be a bool"):
        make_calibrator("cc-disc", {"adaptive": "yes"})
    with pytest.raises(ParamError, match="'grid' or 'tree'") as info:
        make_calibrator("cc-disc", {"adaptive": True, "discretiser": "tile"})
    assert info.value.param == "discretiser"
    assert make_calibrator("cc-disc", {"quantiles": [0.2, 0.8]}).quantiles == (0.2, 0.8)


def test_calibrator_errors_collects_every_bad_value() -> None:
    errs = calibrator_errors("cc-disc", {"alpha": 2.0, "bins": 0, "min_calib": 900})
    assert [e.params for e in errs] == [("alpha",), ("bins",), ("min_calib", "max_calib")]
    assert calibrator_errors("cc-nn", {"k": 5}) == []


# ---- the checks: ParamError(param) with the parameter, the value and what is allowed ----


@pytest.mark.parametrize(
    ("call", "param", "words"),
    [
        (lambda: CCDisc(alpha=1.0), "alpha", ["alpha", "greater than 0", "less than 1", "1.0"]),
        (lambda: CCDisc(bins=1001), "bins", ["bins", "less than or equal to 1000", "1001"]),
        (lambda: CCDisc(bins=True), "bins", ["an int", "True"]),
        (lambda: CCDisc(quantiles=(0.5, 0.5)), "quantiles", ["0 <= lo < hi <= 1", "(0.5, 0.5)"]),
        (lambda: CCDisc(quantiles=(0.1, 0.5, 0.9)), "quantiles", ["[lo, hi]"]),
        (lambda: CCDisc(min_calib=0), "min_calib", ["greater than or equal to 1", "0"]),
        (lambda: CCDisc(max_depth=-1), "max_depth", ["greater than or equal to 0", "-1"]),
        (lambda: CCDisc(tree_criterion="gini"), "tree_criterion", ["'median'", "'gini'"]),
        (lambda: CCDisc(truncation_as_terminal=1), "truncation_as_terminal", ["a bool", "1"]),
        (lambda: CCNN(k=2.5), "k", ["an int", "2.5"]),
        (lambda: CCNN(max_distance_quantile=1.01), "max_distance_quantile", ["less than or"]),
        (lambda: CCNN(alpha=float("nan")), "alpha", ["nan"]),
        (lambda: AdaptiveCCDisc(eta=float("inf")), "eta", ["greater than 0", "inf"]),
    ],
)
def test_constructor_checks_name_param_value_and_allowed(call, param, words) -> None:
    with pytest.raises(ParamError) as info:
        call()
    assert info.value.param == param
    for w in words:
        assert w in str(info.value), str(info.value)


def test_check_helpers() -> None:
    assert check_int("n", np.int64(3), 1) == 3 and type(check_int("n", np.int64(3))) is int
    assert check_float("x", 1, ge=0) == 1.0
    assert check_choice("c", "b", ("a", "b")) == "b"
    assert check_quantiles([0, 1]) == (0.0, 1.0)
    with pytest.raises(ParamError, match="c must be one of \\('a',\\), got \\['a'\\]"):
        check_choice("c", ["a"], ("a",))
    with pytest.raises(ParamError, match="quantiles"):
        check_quantiles("ab")
    err = ParamError(("a", "b"), "a and b disagree")
    assert err.param == "a" and err.params == ("a", "b") and isinstance(err, ValueError)
    # max_distance_quantile is a closed interval: both ends are well-defined quantiles
    assert CCNN(max_distance_quantile=0.0).max_distance_quantile == 0.0
    assert CCNN(max_distance_quantile=1).max_distance_quantile == 1.0
