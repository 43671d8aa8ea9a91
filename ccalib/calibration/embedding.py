"""The Q-network's learned feature space for CC-NN (thesis §6.2; docs/semantics.md#cc-nn):
the activations of its last hidden layer, computed in numpy from the weights of its hidden
layers, so a calibrator carries them in its own files (npz, no pickle, no torch).

An MLP Q-network (SB3's ``MlpPolicy``) is Linear -> ReLU -> ... -> Linear -> ReLU -> Linear;
the embedding of a state is the output of the last ReLU: h_0 = s, h_i = max(0, W_i h_{i-1} +
b_i). It is computed in float32, as the network computes it.
"""

from __future__ import annotations

import numpy as np

Layers = list[tuple[np.ndarray, np.ndarray]]
"""Hidden layers in order: weight (out, in) and bias (out,) of each Linear, each one followed
by a ReLU."""


def check_layers(layers: Layers, obs_dim: int | None = None) -> Layers:
    """float32 copies of ``layers``; ValueError unless there is at least one, the shapes
    chain, and the first takes ``obs_dim`` inputs (when given)."""
    if not layers:
        raise ValueError("the Q-network has no hidden layer: features='embedding' needs one")
    out: Layers = []
    width = obs_dim
    for i, (w, b) in enumerate(layers):
        w32, b32 = np.asarray(w, dtype=np.float32), np.asarray(b, dtype=np.float32)
        if w32.ndim != 2 or b32.shape != (w32.shape[0],) or (width not in (None, w32.shape[1])):
            raise ValueError(
                f"hidden layer {i}: weight {w32.shape} and bias {b32.shape} do not follow a "
                f"layer of width {width}"
            )
        out.append((w32.copy(), b32.copy()))
        width = w32.shape[0]
    return out


def embed(layers: Layers, obs: np.ndarray) -> np.ndarray:
    """(B, obs_dim) states -> (B, width of the last hidden layer) float64 activations."""
    h = np.asarray(obs, dtype=np.float32)
    for w, b in layers:
        h = np.maximum(h @ w.T + b, np.float32(0.0))
    return h.astype(np.float64)


def layers_to_arrays(layers: Layers) -> dict[str, np.ndarray]:
    """``{"embed_w0": ..., "embed_b0": ..., ...}`` for a calibrator's npz."""
    out = {}
    for i, (w, b) in enumerate(layers):
        out[f"embed_w{i}"], out[f"embed_b{i}"] = w, b
    return out


def layers_from_arrays(arrays: dict[str, np.ndarray]) -> Layers:
    """The inverse of :func:`layers_to_arrays` (empty when the arrays hold no layer)."""
    n = sum(1 for k in arrays if k.startswith("embed_w"))
    return [(arrays[f"embed_w{i}"], arrays[f"embed_b{i}"]) for i in range(n)]
