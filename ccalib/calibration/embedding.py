"""The Q-network's learned feature space for CC-NN (thesis §6.2; docs/semantics.md#cc-nn):
the activations of its last hidden layer, computed in numpy from the weights of its hidden
layers, so a calibrator carries them in its own files (npz, no pickle, no torch).

An MLP Q-network (SB3's ``MlpPolicy``) is Linear -> ReLU -> ... -> Linear -> ReLU -> Linear;
the embedding of a state is the output of the last ReLU: h_0 = s, h_i = max(0, W_i h_{i-1} +
b_i). A convolutional one (``CnnPolicy``'s NatureCNN) first reads the flattened observation as
an image (:class:`Image`: the env's layout, permuted to the network's (C, H, W)), applies
Conv2d -> ReLU layers (:class:`Conv`, no padding) and flattens their output in (C, H, W)
order before its Linear -> ReLU layers. Everything is computed in float32, as the network
computes it; a convolution is a matrix product over the image's patches (im2col with numpy's
stride tricks). An image the network divides by 255 has that division in the first layer's
weight (convolution and Linear layers are linear in their input).

Layers are a list in that order: at most one :class:`Image` first, then :class:`Conv` layers
(only after an :class:`Image`), then Linear layers ``(weight (out, in), bias (out,))``; an
MLP's layers are Linear layers only, in the format (and the npz keys ``embed_w{i}``,
``embed_b{i}``) they always had.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

CHUNK_VALUES = 2**23
"""float32 values (32 MiB) of one layer's patch matrix per chunk of rows in :func:`embed`."""


class Image(NamedTuple):
    """How a flattened observation (B, prod(shape)) becomes the network's (B, C, H, W) input:
    reshaped to (B, *shape), the env's own layout, then each image's axes permuted by
    ``axes`` (``np.transpose(image, axes)``): (2, 0, 1) for a channel-last (H, W, C) env that
    SB3 transposed (``VecTransposeImage``), (0, 1, 2) for a channel-first one."""

    shape: tuple[int, int, int]
    axes: tuple[int, int, int] = (0, 1, 2)

    @property
    def chw(self) -> tuple[int, int, int]:
        """The network's (C, H, W)."""
        return tuple(self.shape[a] for a in self.axes)  # type: ignore[return-value]


class Conv(NamedTuple):
    """A Conv2d without padding, dilation or groups, followed by a ReLU: ``weight`` (out, in,
    kh, kw) and ``bias`` (out,) float32, ``stride`` (sh, sw)."""

    weight: np.ndarray
    bias: np.ndarray
    stride: tuple[int, int] = (1, 1)


Linear = tuple[np.ndarray, np.ndarray]
"""weight (out, in) and bias (out,) of a Linear layer, followed by a ReLU."""
Layer = Image | Conv | Linear
Layers = list[Layer]
"""Hidden layers in order, each a tuple: an optional :class:`Image` ``(shape, axes)``,
:class:`Conv` layers ``(weight (out, in, kh, kw), bias (out,), stride)``, Linear layers
``(weight (out, in), bias (out,))``. Plain tuples of those fields are read as those layers
(a 3-tuple is a convolution; a pair whose first item is 1-D, the image's shape, an image),
so a Q-network's owner builds them without this module."""


def _as_layer(layer: Any) -> Layer:
    """``layer`` as an :class:`Image`, a :class:`Conv` or a Linear pair (by its fields)."""
    if isinstance(layer, Image | Conv):
        return layer
    items = tuple(layer)
    if len(items) == 3:
        return Conv(*items)
    if len(items) == 2 and np.ndim(items[0]) == 1:
        return Image(*items)
    return items  # type: ignore[return-value]  # a Linear pair (checked by check_layers)


def _conv_out(size: tuple[int, int], conv: Conv) -> tuple[int, int]:
    """(H, W) of a convolution's output on (H, W) inputs (no padding)."""
    kh, kw = conv.weight.shape[2:]
    return (size[0] - kh) // conv.stride[0] + 1, (size[1] - kw) // conv.stride[1] + 1


def _check_image(layer: Image, obs_dim: int | None) -> Image:
    shape = tuple(int(n) for n in np.asarray(layer.shape).reshape(-1))
    axes = tuple(int(n) for n in np.asarray(layer.axes).reshape(-1))
    if len(shape) != 3 or min(shape) < 1 or sorted(axes) != [0, 1, 2]:
        raise ValueError(
            f"the embedding's image has shape {shape} and axes {axes}; allowed: three sizes "
            ">= 1 and a permutation of (0, 1, 2)"
        )
    if obs_dim is not None and math.prod(shape) != obs_dim:
        raise ValueError(
            f"the embedding's image {shape} has {math.prod(shape)} values; the observations "
            f"have {obs_dim}"
        )
    return Image(shape, axes)  # type: ignore[arg-type]


def _check_conv(
    i: int, layer: Conv, chw: tuple[int, int, int], copy: bool
) -> tuple[Conv, tuple[int, ...]]:
    """``layer`` in float32 (a copy with ``copy``) and its output's (C, H, W) on (C, H, W)
    ``chw`` inputs."""
    w, b = np.asarray(layer.weight, np.float32), np.asarray(layer.bias, np.float32)
    stride = tuple(int(s) for s in np.asarray(layer.stride).reshape(-1))
    ok = w.ndim == 4 and b.shape == (w.shape[0],) and w.shape[1] == chw[0]
    ok = ok and len(stride) == 2 and min(stride) >= 1 and w.shape[2] <= chw[1]
    if not ok or w.shape[3] > chw[2]:
        raise ValueError(
            f"hidden layer {i}: convolution weight {w.shape}, bias {b.shape} and stride "
            f"{stride} do not follow an image of (C, H, W) {chw}"
        )
    conv = Conv(w.copy(), b.copy(), stride) if copy else Conv(w, b, stride)  # type: ignore[arg-type]
    return conv, (w.shape[0], *_conv_out(chw[1:], conv))


def check_layers(layers: Layers, obs_dim: int | None = None, *, copy: bool = True) -> Layers:
    """float32 copies of ``layers`` (the arrays themselves when already float32 and not
    ``copy``); ValueError unless there is at least one layer with weights, they come in the
    order of :data:`Layers`, the shapes chain, and the first takes ``obs_dim`` inputs (when
    given: the flattened observation's width)."""
    if not any(not isinstance(_as_layer(layer), Image) for layer in layers):
        raise ValueError("the Q-network has no hidden layer: features='embedding' needs one")
    out: Layers = []
    width = obs_dim
    chw: tuple[int, ...] | None = None  # the (C, H, W) of the image so far, None once flat
    for i, layer in enumerate(map(_as_layer, layers)):
        if isinstance(layer, Image):
            if i != 0:
                raise ValueError(f"hidden layer {i}: an image input comes first")
            image = _check_image(layer, obs_dim)
            out.append(image)
            chw, width = image.chw, math.prod(image.shape)
        elif isinstance(layer, Conv):
            if chw is None:
                raise ValueError(
                    f"hidden layer {i}: a convolution needs the image before it (an Image "
                    "first, no Linear layer between)"
                )
            conv, chw = _check_conv(i, layer, chw, copy)  # type: ignore[arg-type]
            out.append(conv)
            width = math.prod(chw)
        else:
            w, b = layer
            w32, b32 = np.asarray(w, dtype=np.float32), np.asarray(b, dtype=np.float32)
            if w32.ndim != 2 or b32.shape != (w32.shape[0],) or (width not in (None, w32.shape[1])):
                raise ValueError(
                    f"hidden layer {i}: weight {w32.shape} and bias {b32.shape} do not follow "
                    f"a layer of width {width}"
                )
            out.append((w32.copy(), b32.copy()) if copy else (w32, b32))
            chw, width = None, w32.shape[0]
    return out


def feature_width(layers: Layers) -> int:
    """The width of the embedding: the last layer's output size (a convolution's C * H * W)."""
    return _widths(check_layers(layers, copy=False))[-1]


def _widths(layers: Layers) -> list[int]:
    """Each layer's flattened output size."""
    out: list[int] = []
    chw: tuple[int, ...] = ()
    for layer in layers:
        if isinstance(layer, Image):
            chw = layer.chw
        elif isinstance(layer, Conv):
            chw = (layer.weight.shape[0], *_conv_out(chw[1:], layer))  # type: ignore[arg-type]
        else:
            chw = (layer[0].shape[0],)
        out.append(math.prod(chw))
    return out


def _conv(x: np.ndarray, conv: Conv) -> np.ndarray:
    """(B, H, W, C) float32 channel-last images -> (B, H', W', out) float32 ReLU(conv): each
    output is the product of its (C, kh, kw) patch with the (out, C * kh * kw) weight."""
    out, _, kh, kw = conv.weight.shape
    sh, sw = conv.stride
    windows = sliding_window_view(x, (kh, kw), axis=(1, 2))[:, ::sh, ::sw]  # (B, H', W', C, kh, kw)
    b, oh, ow = windows.shape[:3]
    patches = windows.reshape(b * oh * ow, -1)  # im2col: the one copy
    h = patches @ conv.weight.reshape(out, -1).T + conv.bias
    return np.maximum(h, np.float32(0.0)).reshape(b, oh, ow, out)


def _rows_per_chunk(layers: Layers) -> int:
    """Rows :func:`embed` takes at once: a layer's patch matrix stays within CHUNK_VALUES."""
    most = 1
    chw: tuple[int, ...] = ()
    for layer in layers:
        if isinstance(layer, Image):
            chw = layer.chw
        elif isinstance(layer, Conv):
            oh, ow = _conv_out(chw[1:], layer)  # type: ignore[arg-type]
            most = max(most, oh * ow * math.prod(layer.weight.shape[1:]))
            chw = (layer.weight.shape[0], oh, ow)
    return max(1, CHUNK_VALUES // most)


def _embed_rows(layers: Layers, h: np.ndarray) -> np.ndarray:
    """(B, obs_dim) float32 -> (B, width) float32 activations of the last layer."""
    for layer in layers:
        if isinstance(layer, Image):
            image = h.reshape(len(h), *layer.shape).transpose(0, *(1 + a for a in layer.axes))
            h = image.transpose(0, 2, 3, 1)  # (B, H, W, C): the patches of a channel are rows
        elif isinstance(layer, Conv):
            h = _conv(h, layer)
        else:
            if h.ndim == 4:  # flattened as torch's nn.Flatten does: (C, H, W) order
                h = h.transpose(0, 3, 1, 2).reshape(len(h), -1)
            w, b = layer
            h = np.maximum(h @ w.T + b, np.float32(0.0))
    if h.ndim == 4:
        h = h.transpose(0, 3, 1, 2).reshape(len(h), -1)
    return h


def embed(layers: Layers, obs: np.ndarray) -> np.ndarray:
    """(B, obs_dim) flattened states -> (B, width of the last hidden layer) float64
    activations (convolutional layers: at most CHUNK_VALUES patch values at a time)."""
    h = np.asarray(obs, dtype=np.float32)
    layers = [_as_layer(layer) for layer in layers]
    if not any(isinstance(layer, Conv) for layer in layers):
        return _embed_rows(layers, h).astype(np.float64)
    step = _rows_per_chunk(layers)
    if len(h) <= step:
        return _embed_rows(layers, h).astype(np.float64)
    return np.concatenate(
        [_embed_rows(layers, h[i : i + step]).astype(np.float64) for i in range(0, len(h), step)]
    )


def layers_to_arrays(layers: Layers) -> dict[str, np.ndarray]:
    """``{"embed_w0": ..., "embed_b0": ..., ...}`` for a calibrator's npz: the Linear layers
    in order as ``embed_w{i}`` / ``embed_b{i}``; an image input as ``embed_image_shape`` and
    ``embed_image_axes`` (3,) int64; the convolutions in order as ``embed_conv_w{j}``,
    ``embed_conv_b{j}`` and ``embed_conv_stride{j}`` ((2,) int64)."""
    out: dict[str, np.ndarray] = {}
    linear = conv = 0
    for layer in map(_as_layer, layers):
        if isinstance(layer, Image):
            out["embed_image_shape"] = np.asarray(layer.shape, dtype=np.int64)
            out["embed_image_axes"] = np.asarray(layer.axes, dtype=np.int64)
        elif isinstance(layer, Conv):
            out[f"embed_conv_w{conv}"], out[f"embed_conv_b{conv}"] = layer.weight, layer.bias
            out[f"embed_conv_stride{conv}"] = np.asarray(layer.stride, dtype=np.int64)
            conv += 1
        else:
            out[f"embed_w{linear}"], out[f"embed_b{linear}"] = layer
            linear += 1
    return out


def layers_from_arrays(arrays: dict[str, np.ndarray]) -> Layers:
    """The inverse of :func:`layers_to_arrays` (empty when the arrays hold no layer)."""
    layers: Layers = []
    if "embed_image_shape" in arrays:
        shape = tuple(int(n) for n in arrays["embed_image_shape"])
        layers.append(Image(shape, tuple(int(n) for n in arrays["embed_image_axes"])))  # type: ignore[arg-type]
    n_conv = sum(1 for k in arrays if k.startswith("embed_conv_w"))
    layers += [
        Conv(arrays[f"embed_conv_w{j}"], arrays[f"embed_conv_b{j}"],
             tuple(int(s) for s in arrays[f"embed_conv_stride{j}"]))  # type: ignore[arg-type]
        for j in range(n_conv)
    ]  # fmt: skip
    n = sum(1 for k in arrays if k.startswith("embed_w"))
    return layers + [(arrays[f"embed_w{i}"], arrays[f"embed_b{i}"]) for i in range(n)]
