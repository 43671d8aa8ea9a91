"""save/load round trips (npz + json, no pickle) and clear errors on bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from calibration_synth import mlp_q, random_transitions

from ccalib.calibration import CCNN, AdaptiveCCDisc, CCDisc

CALIBRATORS = [
    (CCDisc, {"alpha": 0.1, "bins": 3, "min_calib": 20}),
    (CCDisc, {"alpha": 0.1, "bins": 3, "min_calib": 10, "discretiser": "tile", "n_tilings": 3}),
    (CCDisc, {"alpha": 0.1, "min_calib": 10, "discretiser": "tree", "min_samples_leaf": 30}),
    (AdaptiveCCDisc, {"alpha": 0.1, "bins": 3, "min_calib": 20, "eta": 0.05}),
    (CCNN, {"alpha": 0.1, "k": 10}),
    (CCNN, {"alpha": 0.1, "k": 10, "action_as_feature": True, "index": "brute"}),
]


def _fit(cls, kwargs):
    rng = np.random.default_rng(0)
    q_fn = mlp_q(3, 2)
    return cls(**kwargs).fit(random_transitions(600, 3, 2, rng), q_fn, 0.99)


@pytest.mark.parametrize(("cls", "kwargs"), CALIBRATORS)
def test_round_trip_identical(tmp_path, cls, kwargs) -> None:
    cal = _fit(cls, kwargs)
    cal.save(tmp_path / "cal")
    back = cls.load(tmp_path / "cal")
    query = np.random.default_rng(1).standard_normal((300, 3)) * 1.5
    for a, b in zip(
        cal.offsets_with_fallback(query), back.offsets_with_fallback(query), strict=True
    ):
        np.testing.assert_array_equal(a, b)
    assert back.get_params() == cal.get_params()
    assert json.loads(json.dumps(back.summary())) == json.loads(json.dumps(cal.summary()))


def test_bad_files(tmp_path) -> None:
    cal = _fit(CCDisc, {"alpha": 0.1, "bins": 3, "min_calib": 20})
    cal.save(tmp_path / "c")
    npz = tmp_path / "c" / "arrays.npz"
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="checksum"):
        CCDisc.load(tmp_path / "c")
    cal.save(tmp_path / "c")
    with pytest.raises(ValueError, match="cannot load it as CCNN"):
        CCNN.load(tmp_path / "c")
    (tmp_path / "c" / "calibrator.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        CCDisc.load(tmp_path / "c")
    with pytest.raises(FileNotFoundError, match="calibrator file missing"):
        CCDisc.load(tmp_path / "nowhere")
    (tmp_path / "c" / "arrays.npz").unlink()
    with pytest.raises(FileNotFoundError, match="arrays.npz"):
        CCDisc.load(tmp_path / "c")


def test_edited_metadata_is_rejected(tmp_path) -> None:
    cal = _fit(CCDisc, {"alpha": 0.1, "bins": 3, "min_calib": 20})
    cal.save(tmp_path / "c")
    meta_path = tmp_path / "c" / "calibrator.json"
    doc = json.loads(meta_path.read_text())
    del doc["meta"]["fallback"]
    meta_path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="incomplete"):
        CCDisc.load(tmp_path / "c")
    doc["meta"]["params"]["alpha"] = 2.0
    meta_path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="alpha"):
        CCDisc.load(tmp_path / "c")


def test_save_before_fit() -> None:
    with pytest.raises(RuntimeError, match="not fitted"):
        CCDisc().save("/tmp/never")
