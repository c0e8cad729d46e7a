"""Torch mirror of ``bus.quant``'s b-bit message quantisation, with a straight-through gradient."""

from __future__ import annotations

import torch

MAX_BITS = 32


class _QuantiseSTE(torch.autograd.Function):
    """Forward: exactly ``bus.quant.roundtrip``; backward: identity (straight-through)."""

    @staticmethod
    def forward(ctx: object, x: torch.Tensor, bits: torch.Tensor) -> torch.Tensor:  # noqa: ARG004
        return quantise_values(x.detach(), bits)

    @staticmethod
    def backward(ctx: object, grad: torch.Tensor) -> tuple[torch.Tensor, None]:  # noqa: ARG004
        return grad, None


def quantise_values(x: torch.Tensor, bits: torch.Tensor | int) -> torch.Tensor:
    """What a receiver sees of ``x [..., d]`` (float32) sent at ``bits`` (int or ``[...]``).

    The same three lines as ``bus.quant`` in float64: ``scale = (hi - lo) / (2**b - 1)``,
    ``code = clip(floor((x - lo) / scale + 0.5), 0, 2**b - 1)``, ``x_hat = float32(lo + code *
    scale)``, per message (last axis); a constant message has scale 0 and is sent exactly;
    ``b = 32`` sends the raw float32 values.
    """
    values = x.to(torch.float32)
    b = torch.as_tensor(bits, dtype=torch.int64, device=x.device).expand(values.shape[:-1])
    lo = values.amin(dim=-1).to(torch.float64)
    hi = values.amax(dim=-1).to(torch.float64)
    levels = (2.0 ** torch.clamp(b, max=31).to(torch.float64)) - 1.0
    scale = (hi - lo) / levels
    safe = torch.where(scale > 0, scale, torch.ones_like(scale))
    t = (values.to(torch.float64) - lo[..., None]) / safe[..., None]
    codes = torch.minimum(torch.clamp(torch.floor(t + 0.5), min=0.0), levels[..., None])
    codes = torch.where(scale[..., None] > 0, codes, torch.zeros_like(codes))
    out = (lo[..., None] + codes * scale[..., None]).to(torch.float32)
    return torch.where((b == MAX_BITS)[..., None], values, out)


def quantise_ste(x: torch.Tensor, bits: torch.Tensor | int) -> torch.Tensor:
    """``quantise_values`` in the forward pass, gradient passed straight through to ``x``."""
    b = torch.as_tensor(bits, dtype=torch.int64, device=x.device).expand(x.shape[:-1])
    out: torch.Tensor = _QuantiseSTE.apply(x, b)
    return out
