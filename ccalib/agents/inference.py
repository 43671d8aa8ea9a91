"""An agent's online Q-network as inference weights: what an exported bundle holds.

An SB3 DQN zip keeps everything training needs: the online network, the target network, the
optimiser's state and pickled training state (≈ 1.1 MB for the thesis CartPole agent, half
of it the optimiser). A Q-value needs the online network only (docs/semantics.md#q-used-in-scores).
:func:`pack` keeps exactly that, in the container of :mod:`ccalib.agents.torchnet` (one
deterministic zip, no timestamps of its own):

- ``qnet.json``: ``{"format": "ccalib-sb3-qnet/1", "data": {...}}``, ``data`` the readable
  fields of the SB3 zip's ``data`` entry that :mod:`ccalib.agents.sb3zip` reads (the spaces,
  the policy class, ``policy_kwargs``, ``gamma``, ``ccalib_algo`` and the plain-number
  hyperparameters) with every ``":serialized:"`` pickle left out;
- ``weights.pt``: the online network's ``state_dict`` (``q_net.*``, a QR-DQN's
  ``quantile_net.*``), written by ``torch.save`` and read with ``weights_only=True``.

:mod:`ccalib.agents.sb3zip` reads these bytes (:func:`ccalib.agents.torchnet.is_inference`) as it reads an SB3 zip (the target network is
given the online one's weights: it changes no Q-value), so every loader takes them: ccalib's
own agents, imported agents and the calibrated pyfunc policy, with the Q-values of the
original zip bit for bit. Packing is idempotent: packed bytes (and a packed torch Q-network,
already weights only) are returned unchanged.
"""

from __future__ import annotations

import io
from typing import Any

import torch as th

from ccalib.agents import sb3zip, torchnet

FORMAT = torchnet.INFERENCE_FORMAT
# the fields of an SB3 zip's data entry a packed agent keeps (what sb3zip reads)
FIELDS = ("observation_space", "action_space", "policy_class", "policy_kwargs", "gamma",
          "ccalib_algo", *sb3zip.NUMBERS)  # fmt: skip
# the readable items kept of a field that SB3 wrote as a pickle with its attributes beside it
ITEMS = {
    "observation_space": (":type:", "dtype", "_shape", "shape", "low", "high"),
    "action_space": (":type:", "n", "start", "dtype"),
    "policy_class": (":type:", "__module__", "__init__"),
}


def _readable(key: str, value: Any) -> Any:
    """``value`` of ``data[key]`` without its pickle (and, for a space or the policy class,
    with only the items sb3zip reads)."""
    if not isinstance(value, dict):
        return value
    keep = ITEMS.get(key)
    return {
        k: v for k, v in value.items() if k != sb3zip.SERIALIZED and (keep is None or k in keep)
    }


def pack(blob: bytes, name: str = "model") -> bytes:
    """The inference weights of an SB3 DQN or sb3-contrib QR-DQN zip (the module docstring);
    ``blob`` itself when it is packed already (inference weights, or a packed torch
    Q-network). ValueError naming ``name`` when the zip is unreadable (as sb3zip reads it)."""
    blob = bytes(blob)
    if torchnet.packed_format(blob) is not None:
        return blob
    data = sb3zip.read_json(blob, name)
    sb3zip.read_data(blob, name)  # every field it needs is readable (else: ValueError)
    state = sb3zip.read_weights(blob, name)
    prefix = torchnet.online_prefix(state)
    online = {
        k: v.detach().clone().contiguous()
        for k, v in sorted(state.items())
        if k.startswith(prefix + ".")
    }
    buffer = io.BytesIO()
    th.save(online, buffer)
    kept = {k: _readable(k, data[k]) for k in FIELDS if k in data}
    return torchnet.write_packed({"format": FORMAT, "data": kept}, buffer.getvalue())
