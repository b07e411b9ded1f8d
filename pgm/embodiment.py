"""Stage 4: the interactive embodiment mapping from the human's dynamics to the robot.

For a human-robot trial, over its frames ``t``::

    h^r_t = f_r(h^r_{t-1}, x^r_{t-1}, u_{t-1})
    z^r_t ~ p(z^r_t | h^r_t) = N(nu(h^r_t), diag tau(h^r_t)^2)
    x^r_{t:t+w} ~ p(x^r | z^r_t)                     (the frozen stage-3 decoder)

The input ``u`` is a declared variant:

* ``dynamics``  -- the mean of ``p(d_t | h^{s1}_t)`` of the frozen stage-2 model run on the
  human of the human-robot trial (the paper's method, "Human Motion Embedding");
* ``human_raw`` -- the raw (normalised) human pose ("Raw Data HR");
* ``none``      -- no input: the robot's own past only ("Raw Data R");
* ``dynamics_pose`` -- ours: the ``dynamics`` mean and the raw pose side by side (``d`` tells the
  gesture and its phase, the pose where the person's arm is).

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

from . import segment_roll
from .dynamics import KL_DIRECTIONS, check_sequence_batch, select
from .nets import GaussianHead, Recurrent, shift_right
from .ops import TORCH

STAGE4_INPUTS = ("dynamics", "human_raw", "none", "dynamics_pose")
STAGE4_OBJECTIVES = ("teacher_forced", "free_running", "both")
ROLLOUT_LATENTS = ("mean", "sample")


def decoded_windows(T: int, stride: int) -> int:
    """Windows a free-running rollout over ``T`` frames decodes: ``ceil((T - 1) / stride)``."""
    return -(-(T - 1) // stride)


def _map_state(fn, state):
    """``fn`` applied to a recurrent state: a tensor, or each tensor of an LSTM pair."""
    return tuple(fn(x) for x in state) if isinstance(state, tuple) else fn(state)


def _cat_states(states: list):
    """Concatenate recurrent states (tensors, or LSTM pairs) along the batch."""
    if isinstance(states[0], tuple):
        return tuple(torch.cat(parts, 0) for parts in zip(*states))
    return torch.cat(states, 0)


def _edge_pad(x: torch.Tensor, T: int) -> torch.Tensor:
    """``(B, t, ...)`` -> ``(B, T, ...)``, ``T >= t``, repeating the last frame."""
    if x.shape[1] >= T:
        return x[:, :T]
    return torch.cat([x, x[:, -1:].expand(x.shape[0], T - x.shape[1], *x.shape[2:])], 1)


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

    def emit_loc(self, state):
        """``loc (B, Z)`` of ``p(z^r_t | h^r_t)`` alone."""
        return self.z_head.loc(self.rnn.output(state))

    def next_window(self, state, decoder, last, *, eps=None, relative: bool = False, loc=None):
        """The window ``x^r_{t:t+w}`` ``(B, w, R)`` decoded from ``z^r_t``: its mean
        (``eps=None``) or ``loc + scale * eps`` (``eps (B, Z)``); with ``relative`` windows
        the decoder's output is a displacement from ``last (B, R)``, the last frame consumed.
        ``loc``: :meth:`emit_loc` of ``state`` where the caller has it (read for the mean window only)."""
        if eps is None:
            z = self.emit_loc(state) if loc is None else loc
        else:
            loc, scale = self.emit(state)
            z = loc + scale * eps
        win = decoder.decode(z)
        return win + last[:, None] if relative else win

    def roll(self, state, last, u_next, decoder, n: int, *, relative: bool, eps=None, stride: int = 1,
             keep_every: int = 0, noise=None):
        """``n`` windows from ``state`` and the last consumed frame ``last (B, R)``;
        ``u_next (B, >= (n - 1) * stride, U)`` the inputs consumed with the fed-back frames;
        ``noise`` (like ``u_next``, ``R`` channels) added to the fed-back frames (training).
        Returns the windows ``(B, n, w, R)`` and, with ``keep_every = k``, the ``(state, last)``
        before every ``k``-th window."""
        wins, marks = [], []
        for i in range(n):
            if keep_every and i % keep_every == 0:
                marks.append((state, last))
            win = self.next_window(state, decoder, last, eps=None if eps is None else eps[:, i], relative=relative)
            wins.append(win)
            if i < n - 1:                        # the last window's frames are never consumed
                for j in range(stride):
                    last = win[:, j] if noise is None else win[:, j] + noise[:, i * stride + j]
                    state = self.step(state, last, u_next[:, i * stride + j])
        return self.ops.stack(wins, 1), marks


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
                 eps: torch.Tensor | None = None, stride: int = 1, segment: int = 0,
                 noise: torch.Tensor | None = None, prime: torch.Tensor | None = None) -> torch.Tensor:
        """The robot chain on its own, exactly as in the closed loop.

        ``xr0 (B, R)`` the first recorded frame (the start pose), ``u (B, T, U)``. The state
        consumes the start pose (with ``u_0``); then at every ``stride``-th step ``t`` it decodes
        the window of frames ``t+1 .. t+w`` and consumes that window's first ``stride`` frames
        (with ``u_{t+1} ..``) as frames ``t+1 .. t+stride`` -- ``stride = 1`` as the receding loop
        executes, ``stride = k`` as the ``chunk`` execution does. Returns the windows
        ``(B, N, w, R)``, ``N = ceil((T - 1) / stride)`` (``[:, i]`` predicts frames ``i * stride + 1 ..``);
        ``eps (B, N, Z)`` draws ``z^r = loc + scale * eps`` (``None``: the means).

        ``segment = K`` frames (with gradients enabled): truncated back-propagation through
        the rollout. The whole rollout runs once without gradients, its state and last frame
        kept every ``K`` frames; then the ``ceil(N / (K / stride))`` segments run again as one
        batch from those (detached) starts, ``K / stride`` windows each, with gradients. The
        windows are the same as the whole rollout's (the forward pass is unchanged); the
        gradient stops at segment boundaries, and the sequential path with gradients is ``K``
        frames instead of ``T``. ``K`` is a multiple of ``stride``; 0: the whole trial. Where the compiled
        kernels apply (:func:`pgm.segment_roll.whole_applies`) the two passes are one: the rollout runs once
        with its activations kept as the segments' (the same windows and gradient to float32 rounding).

        ``noise (B, T, R)``: added to the fed-back frames (``[:, t]`` to frame ``t``; frame 0, the
        start pose, is never perturbed) -- ``model.rollout_feedback_noise`` in training.

        ``prime (B, P, U)``: before it consumes the start pose with ``u_0``, the state consumes it
        ``P`` times with these inputs, as the primed closed loop does (``model.rollout_prime_frames``:
        the inputs of the human's first frame read ``P`` more times).
        """
        B, T = u.shape[:2]
        if not 1 <= stride <= decoder.window:
            raise ValueError(f"stride must be in 1..{decoder.window} (the window), got {stride}")
        if segment < 0 or segment % stride:
            raise ValueError(f"segment must be 0 or a positive multiple of stride={stride}, got {segment}")
        n = decoded_windows(T, stride)
        state = self.initial_state(B, like=xr0)
        for p in range(0 if prime is None else prime.shape[1]):
            state = self.step(state, xr0, prime[:, p])
        state = self.step(state, xr0, u[:, 0])
        per = segment // stride
        nz = None if noise is None else noise[:, 1:]
        if not per or per >= n or not torch.is_grad_enabled():
            return self.roll(state, xr0, u[:, 1:], decoder, n, relative=relative, eps=eps, stride=stride,
                             noise=nz)[0]
        k = -(-n // per)
        if segment_roll.whole_applies(self, decoder, state, xr0, u, nz, stride=stride, eps=eps):
            # one compiled pass over the whole rollout, kept as its segments (pgm.segment_roll.whole_roll): the
            # same windows and truncated gradient as the starts' pass and the segments' below, in one pass
            u_all = _edge_pad(u[:, 1:], k * per)
            n_all = None if nz is None else _edge_pad(nz, k * per)
            wins = segment_roll.whole_roll(self, decoder, state, xr0, u_all, per, k, relative=relative, noise=n_all)
            wins = wins.reshape(k, B, *wins.shape[1:]).transpose(0, 1).reshape(B, k * per, *wins.shape[2:])
            return wins[:, :n]
        marks = self._segment_starts(state, xr0, u, decoder, n, relative=relative, eps=eps, stride=stride,
                                     every=per, noise=nz)
        marks[0] = (state, xr0)                 # the first segment keeps its gradient to the start
        assert len(marks) == k
        states = _cat_states([m[0] for m in marks])                  # (k * B, H), segment-major
        lasts = torch.cat([m[1] for m in marks], 0)
        span = per * stride                      # frames fed back per segment

        def by_segment(x):                       # (B, >= 1, C) per fed-back frame -> (k * B, span, C)
            return _edge_pad(x, k * span).reshape(B, k, span, -1).transpose(0, 1).reshape(k * B, span, -1)

        u_seg = by_segment(u[:, 1:])
        e_seg = None
        if eps is not None:
            e = torch.cat([eps, eps.new_zeros(B, k * per - n, eps.shape[-1])], 1) if k * per > n else eps
            e_seg = e.reshape(B, k, per, -1).transpose(0, 1).reshape(k * B, per, -1)
        n_seg = None if nz is None else by_segment(nz)
        if segment_roll.applies(self, decoder, states, lasts, u_seg, n_seg, stride=stride, eps=e_seg):
            wins = segment_roll.segment_roll(self, decoder, states, lasts, u_seg, per, relative=relative, noise=n_seg)
        else:       # (the compiled forward and backward of pgm.segment_roll where they apply)
            wins, _ = self.roll(states, lasts, u_seg, decoder, per, relative=relative, eps=e_seg, stride=stride,
                                noise=n_seg)
        wins = wins.reshape(k, B, *wins.shape[1:]).transpose(0, 1).reshape(B, k * per, *wins.shape[2:])
        return wins[:, :n]

    def _segment_starts(self, state, xr0, u, decoder, n, *, relative, eps, stride, every, noise=None):
        """``(state, last)`` before every ``every``-th window of the whole rollout, computed
        without gradients: on the CPU, where the compiled kernels are on (:mod:`pgm.kernels`), by
        the stages' numpy mirrors (:mod:`pgm.lean`: the same steps in float32, ~1e-6 apart from
        torch's; this sequential pass over the whole trial was ~40 % of a stage-4 step in eager
        torch); else in torch's inference mode (then copied out as plain tensors)."""
        from . import kernels

        if kernels.enabled and xr0.device.type == "cpu":
            return self._segment_starts_lean(state, xr0, u, decoder, n, relative=relative, eps=eps, stride=stride,
                                             every=every, noise=noise)
        with torch.inference_mode():
            marks = self.roll(_map_state(torch.Tensor.detach, state), xr0.detach(), u[:, 1:].detach(), decoder, n,
                              relative=relative, eps=None if eps is None else eps.detach(), stride=stride,
                              keep_every=every, noise=None if noise is None else noise.detach())[1]
        return [(_map_state(torch.Tensor.clone, st), last.clone()) for st, last in marks]

    def _segment_starts_lean(self, state, xr0, u, decoder, n, *, relative, eps, stride, every, noise=None):
        from . import segment_starts as compiled
        from .kernels import one_blas_thread
        from .lean import lean

        def arr(t):
            return None if t is None else t.detach().cpu().numpy().astype("float64")

        def back(a):
            return torch.as_tensor(a, dtype=xr0.dtype)

        mirror, dec = lean(self), lean(decoder)
        if compiled.applies(mirror, dec):
            # the whole pass in one compiled loop, the trials split over torch's threads (pgm.segment_starts)
            with one_blas_thread():
                marks = compiled.segment_starts(mirror, dec, arr(state), arr(xr0), arr(u[:, 1:]), n, relative=relative,
                                                stride=stride, every=every, noise=arr(noise), eps=arr(eps),
                                                threads=torch.get_num_threads())
            return [(back(st), back(last)) for st, last in marks]
        # one BLAS thread: the kernels' products are small (B x 192), and a second OpenBLAS thread fights
        # torch's OpenMP pool for the cores (a stage-4 step 0.42 s with it, 0.34 s without, torch alone 0.38 s)
        with one_blas_thread():
            marks = mirror.roll(_map_state(arr, state), arr(xr0), arr(u[:, 1:]), dec, n,
                                relative=relative, eps=arr(eps), stride=stride, keep_every=every,
                                noise=arr(noise))[1]
        return [(_map_state(back, st), back(last)) for st, last in marks]

    def free_running_model(self, batch: dict, *, decoder, relative: bool, latent: str = "mean",
                           idx: torch.Tensor | None = None, size: int | None = None, stride: int = 1,
                           segment: int = 0, tool=None, tool_scale: float = 0.0) -> None:
        """The robot chain's generative program, scored against the recorded windows.

        ``batch``: ``xr (B, T, R)``, ``u (B, T, U)``, optionally ``xr0 (B, R)`` the start pose
        of each rollout (default the recorded first frame), ``target (B, T, w, R)`` the recorded
        windows (absolute, normalised; ``[:, t]`` holds frames ``t .. t+w-1``) and
        ``target_mask (B, T, w)``; the window decoded after frame ``t`` is scored against
        ``target[:, t + 1]`` (:meth:`free_run`, every ``stride`` frames; optional ``u_prime (B, P, U)``
        primes each rollout's state, :meth:`free_run`'s ``prime``; optional ``feedback_noise
        (B, T, R)`` perturbs the frames fed back, :meth:`free_run`'s ``noise``; each scored window then
        counts ``stride`` times, so that the objective weighs the same frames whatever the
        stride); ``decoder`` the frozen stage-3 embedding; ``segment`` truncates the
        back-propagation through the rollout (:meth:`free_run`). Its plates are ``rollouts`` and
        ``steps`` (so that the ``both`` objective can run it beside the teacher-forced program).

        ``tool`` (a differentiable map of normalised robot frames ``(..., R)`` to tool points
        ``(..., 3)`` m) with ``tool_scale > 0`` and ``batch["target_tool"] (B, T, 3)`` (the recorded
        frames' tool points): the first frame of every decoded window -- the one the receding loop
        commands -- is also scored by where it puts the tool, ``Normal(tool(frame), tool_scale)`` at
        the recorded point, a custom factor ``tool`` in the same plates (``model.stage4_tool_scale_m``).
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
                wins = self.free_run(xr0, sub["u"], decoder, relative=relative, eps=eps, stride=stride,
                                     segment=segment, noise=sub.get("feedback_noise"), prime=sub.get("u_prime"))
                fm = sub["target_mask"][:, at]
                obs = decoder.window_dist(wins, fm)
                pyro.sample("x_r", obs, obs=sub["target"][:, at])
                if tool is not None and tool_scale > 0:
                    where = dist.Normal(tool(wins[:, :, 0]), tool_scale).log_prob(sub["target_tool"][:, at])
                    pyro.factor("tool", where.sum(-1) * fm[..., 0])

    def free_running_guide(self, batch: dict, *, decoder, relative: bool, latent: str = "mean",
                           idx: torch.Tensor | None = None, size: int | None = None, stride: int = 1,
                           segment: int = 0, tool=None, tool_scale: float = 0.0) -> None:
        pyro.module(self.name, self)
        if latent != "sample":
            return
        sub = select(batch, idx)
        B, T = sub["xr"].shape[:2]
        n = decoded_windows(T, stride)
        with pyro.plate("rollouts", size or B, subsample=torch.arange(B), dim=-2):
            with pyro.plate("steps", n, dim=-1), pyro.poutine.scale(scale=float(stride)):
                pyro.sample("eps_r", dist.Normal(sub["xr"].new_zeros(self.z_dim), 1.0).to_event(1))
