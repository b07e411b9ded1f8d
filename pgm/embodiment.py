"""Stage 4: the interactive embodiment mapping from the human's dynamics to the robot.

For a human-robot trial, over its frames ``t``::

    h^r_t = f_r(h^r_{t-1}, x^r_{t-1}, u_{t-1})
    z^r_t ~ p(z^r_t | h^r_t) = N(nu(h^r_t), diag tau(h^r_t)^2)
    x^r_{t:t+w} ~ p(x^r | z^r_t)                     (the frozen stage-3 decoder)

The input ``u`` is a declared variant:

* ``dynamics``  -- the mean of ``p(d_t | h^{s1}_t)`` of the frozen stage-2 model run on the
  human of the human-robot trial (the paper's method, "Human Motion Embedding");
* ``human_raw`` -- the raw (normalised) human pose ("Raw Data HR");
* ``none``      -- no input: the robot's own past only ("Raw Data R").

Two objectives (``stage4_objective``), as two Pyro programs:

* ``teacher_forced`` (the paper's): ``x^r_{t-1}`` is the *recorded* robot; the loss is
  KL(p(z^r_t | h^r_t) || q(z^r_t | x^r_{t:t+w})) with ``q`` the frozen stage-3 encoder
  (direction declared as in stage 2) -- :meth:`EmbodimentMapping.model` / ``guide``.
* ``free_running``: the robot chain generates its own past, as it must in closed loop.
  The chain consumes the recorded start pose, then draws ``z^r_t`` (its mean, or
  ``loc + scale * eps_t`` with the standard-normal ``eps_t`` the program's latent site,
  whose guide is its prior), decodes the window of the next frames, feeds the window's
  first frame (first ``free_running_stride`` frames) back as the next robot frame(s) and goes
  on; every decoded window is scored
  against the recorded window under the decoder's likelihood --
  :meth:`EmbodimentMapping.free_running_model` / ``free_running_guide``. ``both`` adds the
  two objectives.
"""
from __future__ import annotations

import pyro
import pyro.distributions as dist
import torch
from torch import nn

from .dynamics import KL_DIRECTIONS, check_sequence_batch, select
from .nets import GaussianHead, Recurrent, shift_right
from .ops import TORCH

STAGE4_INPUTS = ("dynamics", "human_raw", "none")
STAGE4_OBJECTIVES = ("teacher_forced", "free_running", "both")
ROLLOUT_LATENTS = ("mean", "sample")


def decoded_windows(T: int, stride: int) -> int:
    """Windows a free-running rollout over ``T`` frames decodes: ``ceil((T - 1) / stride)``."""
    return -(-(T - 1) // stride)


class EmbodimentSteps:
    """One step of the robot chain, one definition for the torch module and its numpy mirror:
    needs ``rnn``, ``z_head``, ``robot_channels``, ``input_dim`` and ``ops``.
    Shapes: ``xr (B, R)``, ``u (B, U)``."""

    ops = TORCH

    def initial_state(self, B: int, like=None):
        """``h^r_0 = f_r(0, 0)``: the state before any frame."""
        zero = self.ops.zeros(B, self.robot_channels + self.input_dim, like=like)
        return self.rnn.step(zero, self.rnn.zero_state(B))

    def step(self, state, xr, u):
        """Consume one robot frame and the input that came with it."""
        return self.rnn.step(self.ops.cat([xr, u]) if self.input_dim else xr, state)

    def emit(self, state):
        """``loc, scale (B, Z)`` of ``p(z^r_t | h^r_t)``."""
        return self.z_head(self.rnn.output(state))

    def next_window(self, state, decoder, last, *, eps=None, relative: bool = False):
        """The window ``x^r_{t:t+w}`` ``(B, w, R)`` decoded from ``z^r_t``: its mean
        (``eps=None``) or ``loc + scale * eps`` (``eps (B, Z)``); with ``relative`` windows
        the decoder's output is a displacement from ``last (B, R)``, the last frame consumed."""
        loc, scale = self.emit(state)
        z = loc if eps is None else loc + scale * eps
        win = decoder.decode(z)
        return win + last[:, None] if relative else win


class EmbodimentMapping(EmbodimentSteps, nn.Module):
    """Teacher-forced ``batch``: ``xr (B, T, R)`` normalised robot joints, ``u (B, T, U)`` the
    input stream (``U = 0`` for ``none``), ``qr_loc, qr_scale (B, T, Z)`` and ``mask (B, T)``.
    Free-running ``batch``: ``xr``, ``u``, ``valid (B, T)`` (frames inside the trial)."""

    def __init__(self, *, robot_channels: int, input_dim: int, z_dim: int, rnn_hidden: int = 64,
                 hidden: int = 64, cell: str = "gru", kl_direction: str = "pq", name: str = "embodiment"):
        super().__init__()
        if kl_direction not in KL_DIRECTIONS:
            raise ValueError(f"kl_direction must be one of {KL_DIRECTIONS}, got {kl_direction!r}")
        self.robot_channels, self.input_dim, self.z_dim = robot_channels, input_dim, z_dim
        self.kl_direction, self.name = kl_direction, name
        self.rnn = Recurrent(robot_channels + input_dim, rnn_hidden, cell)
        self.z_head = GaussianHead(rnn_hidden, z_dim, hidden)

    # ------------------------------------------------------------ teacher forced
    def prior(self, xr: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``xr (B, T, R), u (B, T, U) -> loc, scale (B, T, Z)`` of ``p(z^r_t | h^r_t)``."""
        assert xr.shape[-1] == self.robot_channels and u.shape[-1] == self.input_dim, (xr.shape, u.shape)
        inp = torch.cat([xr, u], dim=-1) if self.input_dim else xr
        return self.z_head(self.rnn(shift_right(inp)))

    def svi_inputs(self, batch: dict, idx: torch.Tensor | None = None) -> tuple[tuple, dict]:
        """Arguments of one teacher-forced SVI step on the trials ``idx`` (the prior computed once)."""
        sub = select(batch, idx)
        return (sub,), {"pass_": self.prior(sub["xr"], sub["u"]), "size": batch["mask"].shape[0]}

    def model(self, batch: dict, *, pass_=None, size: int | None = None) -> None:
        pyro.module(self.name, self)
        B, T = check_sequence_batch(batch, ("xr", "u", "qr_loc"))
        loc, scale = pass_ if pass_ is not None else self.prior(batch["xr"], batch["u"])
        with pyro.plate("trials", size or B, subsample=torch.arange(B), dim=-2):
            m = batch["mask"]
            with pyro.plate("time", T, dim=-1):
                p = dist.Normal(loc, scale).to_event(1)
                if self.kl_direction == "qp":
                    pyro.sample("z_r", p.mask(m))
                else:
                    q = dist.Normal(batch["qr_loc"], batch["qr_scale"]).to_event(1)
                    pyro.factor("kl_r", -torch.distributions.kl_divergence(p, q) * m)

    def guide(self, batch: dict, *, pass_=None, size: int | None = None) -> None:
        pyro.module(self.name, self)
        B, T = check_sequence_batch(batch, ("xr",))
        with pyro.plate("trials", size or B, subsample=torch.arange(B), dim=-2):
            m = batch["mask"]
            with pyro.plate("time", T, dim=-1):
                if self.kl_direction == "qp":
                    q = dist.Normal(batch["qr_loc"], batch["qr_scale"]).to_event(1)
                    pyro.sample("z_r", q.mask(m))

    # ------------------------------------------------------------ free running
    def free_run(self, xr0: torch.Tensor, u: torch.Tensor, decoder, *, relative: bool,
                 eps: torch.Tensor | None = None, stride: int = 1) -> torch.Tensor:
        """The robot chain on its own, exactly as in the closed loop.

        ``xr0 (B, R)`` the first recorded frame (the start pose), ``u (B, T, U)``. The state
        consumes the start pose (with ``u_0``); then at every ``stride``-th step ``t`` it decodes
        the window of frames ``t+1 .. t+w`` and consumes that window's first ``stride`` frames
        (with ``u_{t+1} ..``) as frames ``t+1 .. t+stride`` -- ``stride = 1`` as the receding loop
        executes, ``stride = k`` as the ``chunk`` execution does. Returns the windows
        ``(B, N, w, R)``, ``N = ceil((T - 1) / stride)`` (``[:, i]`` predicts frames ``i * stride + 1 ..``);
        ``eps (B, N, Z)`` draws ``z^r = loc + scale * eps`` (``None``: the means).
        """
        B, T = u.shape[:2]
        if not 1 <= stride <= decoder.window:
            raise ValueError(f"stride must be in 1..{decoder.window} (the window), got {stride}")
        state = self.step(self.initial_state(B, like=xr0), xr0, u[:, 0])
        last = xr0
        wins = []
        t = 0
        while t < T - 1:
            i = len(wins)
            win = self.next_window(state, decoder, last, eps=None if eps is None else eps[:, i], relative=relative)
            wins.append(win)
            for j in range(min(stride, T - 1 - t)):
                last = win[:, j]
                if t + 1 < T - 1:
                    state = self.step(state, last, u[:, t + 1])
                t += 1
        return torch.stack(wins, 1)

    def free_running_model(self, batch: dict, *, decoder, relative: bool, latent: str = "mean",
                           idx: torch.Tensor | None = None, size: int | None = None, stride: int = 1) -> None:
        """The robot chain's generative program, scored against the recorded windows.

        ``batch``: ``xr (B, T, R)``, ``u (B, T, U)``, optionally ``xr0 (B, R)`` the start pose
        of each rollout (default the recorded first frame), ``target (B, T, w, R)`` the recorded
        windows (absolute, normalised; ``[:, t]`` holds frames ``t .. t+w-1``) and
        ``target_mask (B, T, w)``; the window decoded after frame ``t`` is scored against
        ``target[:, t + 1]`` (:meth:`free_run`, every ``stride`` frames; each scored window then
        counts ``stride`` times, so that the objective weighs the same frames whatever the
        stride); ``decoder`` the frozen stage-3 embedding. Its plates are ``rollouts`` and
        ``steps`` (so that the ``both`` objective can run it beside the teacher-forced program).
        """
        pyro.module(self.name, self)
        sub = select(batch, idx)
        B, T = sub["xr"].shape[:2]
        n = decoded_windows(T, stride)
        at = torch.arange(n) * stride + 1          # the frame each decoded window starts at
        with pyro.plate("rollouts", size or B, subsample=torch.arange(B), dim=-2):
            with pyro.plate("steps", n, dim=-1), pyro.poutine.scale(scale=float(stride)):
                eps = None
                if latent == "sample":
                    eps = pyro.sample("eps_r", dist.Normal(sub["xr"].new_zeros(self.z_dim), 1.0).to_event(1))
                xr0 = sub["xr0"] if "xr0" in sub else sub["xr"][:, 0]
                wins = self.free_run(xr0, sub["u"], decoder, relative=relative, eps=eps, stride=stride)
                fm = sub["target_mask"][:, at]
                obs = decoder.obs_dist(wins).mask(fm[..., None].expand(wins.shape)).to_event(2)
                pyro.sample("x_r", obs, obs=sub["target"][:, at])

    def free_running_guide(self, batch: dict, *, decoder, relative: bool, latent: str = "mean",
                           idx: torch.Tensor | None = None, size: int | None = None, stride: int = 1) -> None:
        pyro.module(self.name, self)
        if latent != "sample":
            return
        sub = select(batch, idx)
        B, T = sub["xr"].shape[:2]
        n = decoded_windows(T, stride)
        with pyro.plate("rollouts", size or B, subsample=torch.arange(B), dim=-2):
            with pyro.plate("steps", n, dim=-1), pyro.poutine.scale(scale=float(stride)):
                pyro.sample("eps_r", dist.Normal(sub["xr"].new_zeros(self.z_dim), 1.0).to_event(1))
