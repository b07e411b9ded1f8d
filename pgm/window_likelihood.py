"""Masked windows under a normal likelihood, scored in few passes over the data.

Stage 4's free-running objective scores every decoded robot window of every rollout against
the recorded one: ``(B, n, w, R)`` values a step (~1.4e6 for 32 rollouts of ~640 windows of 10 x 7),
frames past a trial's end masked out. ``Normal(loc, scale).mask(frame_mask).to_event(2)`` builds
that from elementwise operations on the full-size tensors -- the expanded scale's ``log``, the
mask's ``where``, the validation of the expanded parameters -- ~15 passes forward and backward.
:class:`WindowNormal` is the same distribution with the channels summed first::

    log p(x | loc) = sum_k m_k [ -1/2 sum_d ((x_kd - loc_kd) / sigma_d)^2 - sum_d log sigma_d - D log sqrt(2 pi) ]

(``k`` the window's frames, ``m_k`` its frame mask, ``d`` the ``D`` channels, ``sigma (D,)`` one
scale per channel): four passes over the full-size values, the mask applied on ``(..., w)``.
Event shape ``(w, D)``, batch shape ``loc.shape[:-2]``; equal to the masked normal's log density to
float32 rounding, with the same gradients (``tests/pgm/test_window_likelihood.py``).
"""
from __future__ import annotations

import math

import torch
from pyro.distributions import TorchDistribution, constraints

#: set False for ``Normal(...).mask(...).to_event(2)`` (the code path before 2026-12-21's eleventh session;
#: ``benchmarks/train.py --compare-previous``): the same distribution
ENABLED = True

_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


class WindowNormal(TorchDistribution):
    """Windows ``(..., w, D)`` of independent ``Normal(loc, channel_scale[d])`` values whose frames
    ``frame_mask (..., w)`` (bool, broadcast to ``loc.shape[:-1]``) say which count.

    ``log_prob(value (..., w, D)) -> (...)``: the sum over the counted frames (a frame that does not
    count adds 0, as :meth:`~pyro.distributions.TorchDistributionMixin.mask` makes it). Samples are
    drawn for every frame, masked or not (as a masked distribution's are). With validation on, the
    scale and the observed value are checked, not ``loc`` (1.4e6 values a stage-4 step): a non-finite
    ``loc`` gives a non-finite log density, which :func:`inference.svi.fit_stage` stops on as diverged."""

    arg_constraints = {"channel_scale": constraints.positive}
    support = constraints.independent(constraints.real, 2)
    has_rsample = True

    def __init__(self, loc: torch.Tensor, channel_scale: torch.Tensor, frame_mask: torch.Tensor,
                 validate_args=None):
        if loc.dim() < 2:
            raise ValueError(f"loc must be (..., w, D), got {tuple(loc.shape)}")
        if channel_scale.dim() != 1 or channel_scale.shape[0] != loc.shape[-1]:
            raise ValueError(f"channel_scale must be ({loc.shape[-1]},), one per channel of loc "
                             f"{tuple(loc.shape)}, got {tuple(channel_scale.shape)}")
        if frame_mask.dtype != torch.bool:
            raise ValueError(f"frame_mask must be a bool tensor, got {frame_mask.dtype}")
        try:
            frame_mask = frame_mask.expand(loc.shape[:-1])
        except RuntimeError as e:
            raise ValueError(f"frame_mask {tuple(frame_mask.shape)} does not broadcast to the frames of loc "
                             f"{tuple(loc.shape[:-1])}") from e
        self.loc, self.channel_scale, self.frame_mask = loc, channel_scale, frame_mask
        super().__init__(loc.shape[:-2], loc.shape[-2:], validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        batch_shape = torch.Size(batch_shape)
        return WindowNormal(self.loc.expand(batch_shape + self.event_shape), self.channel_scale,
                            self.frame_mask.expand(batch_shape + self.event_shape[:1]), validate_args=False)

    @property
    def mean(self) -> torch.Tensor:
        return self.loc

    @property
    def variance(self) -> torch.Tensor:
        return self.channel_scale.square().expand(self.loc.shape)

    def rsample(self, sample_shape=torch.Size()) -> torch.Tensor:
        shape = self._extended_shape(sample_shape)
        return self.loc + self.channel_scale * torch.randn(shape, dtype=self.loc.dtype, device=self.loc.device)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        if self._validate_args:
            self._validate_sample(value)
        q = ((value - self.loc) / self.channel_scale).square().sum(-1)                  # (..., w)
        per_frame = -0.5 * q - (self.channel_scale.log().sum() + self.loc.shape[-1] * _LOG_SQRT_2PI)
        # (a value with more batch dimensions than loc: where broadcasts the mask over them)
        return torch.where(self.frame_mask, per_frame, per_frame.new_zeros(())).sum(-1)
