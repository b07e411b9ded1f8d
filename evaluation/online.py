"""A lean online predictor for the 40 Hz loop: the trained networks as numpy arrays.

Pyro's tracing machinery belongs in training; at 40 Hz every step must update the
recurrent states with one new frame and predict the robot's next window well inside the
25 ms budget. :class:`LeanPredictor` copies the trained parameters of a run into numpy
arrays (GRU/LSTM cells, the MLP heads and the robot decoder) and runs exactly the
computations of :class:`evaluation.generation.Generator` (tested to match it, and through
it the Pyro models), with no framework overhead:

    update(human_t, robot_t)   consume one observed frame (filtering)
    predict(n_samples)         the robot's next window, mean or S posterior-predictive samples

Shapes: ``human_t (9,)`` in the recording's units (the model's human representation),
``robot_t (7,)`` rad; ``predict`` returns ``(w, 7)`` (mean) or ``(S, w, 7)`` rad.
"""
from __future__ import annotations

import numpy as np
import torch

from pgm.nets import MIN_SCALE


def _linear_layers(seq: torch.nn.Sequential) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    layers = [m for m in seq if isinstance(m, torch.nn.Linear)]
    acts = [isinstance(m, torch.nn.ELU) for m in seq]
    out = []
    for i, lin in enumerate(layers):
        out.append((lin.weight.detach().numpy().T.astype(np.float64).copy(),
                    lin.bias.detach().numpy().astype(np.float64).copy(), i < len(layers) - 1))
    if sum(acts) != len(layers) - 1:
        raise ValueError("expected ELU between the linear layers of an MLP")
    return out


def _mlp(layers, x: np.ndarray) -> np.ndarray:
    for W, b, act in layers:
        x = x @ W + b
        if act:
            x = np.where(x > 0, x, np.expm1(np.minimum(x, 0)))
    return x


def _softplus(x):
    return np.logaddexp(0.0, x)


class _Head:
    def __init__(self, head):
        self.layers = _linear_layers(head.net)
        self.k = head.out_dim

    def __call__(self, x):
        y = _mlp(self.layers, x)
        return y[..., :self.k], _softplus(y[..., self.k:]) + MIN_SCALE


class _Cell:
    """One step of a trained single-layer GRU or LSTM, in numpy (PyTorch's gate layout)."""

    def __init__(self, rnn: torch.nn.Module):
        self.lstm = isinstance(rnn, torch.nn.LSTM)
        g = lambda t: t.detach().numpy().astype(np.float64)
        self.W_ih, self.W_hh = g(rnn.weight_ih_l0).T.copy(), g(rnn.weight_hh_l0).T.copy()
        self.b_ih, self.b_hh = g(rnn.bias_ih_l0), g(rnn.bias_hh_l0)
        self.H = rnn.hidden_size

    def zeros(self, B: int):
        h = np.zeros((B, self.H))
        return (h, h.copy()) if self.lstm else h

    def __call__(self, x, state):
        if self.lstm:
            h, c = state
            gates = x @ self.W_ih + self.b_ih + h @ self.W_hh + self.b_hh
            i, f, gg, o = np.split(gates, 4, axis=-1)
            sig = lambda a: 1.0 / (1.0 + np.exp(-a))
            c = sig(f) * c + sig(i) * np.tanh(gg)
            return sig(o) * np.tanh(c), c
        gi = x @ self.W_ih + self.b_ih
        gh = state @ self.W_hh + self.b_hh
        H = self.H
        r = 1.0 / (1.0 + np.exp(-(gi[..., :H] + gh[..., :H])))
        z = 1.0 / (1.0 + np.exp(-(gi[..., H:2 * H] + gh[..., H:2 * H])))
        n = np.tanh(gi[..., 2 * H:] + r * gh[..., 2 * H:])
        return (1.0 - z) * n + z * state

    @staticmethod
    def hidden(state):
        return state[0] if isinstance(state, tuple) else state


class LeanPredictor:
    """Online filtering and next-window prediction of a trained run (see the module doc)."""

    def __init__(self, models, variant, norms, *, seed: int = 0):
        self.window = variant.window
        self.input = variant.model.stage4_input
        self.relative = variant.model.window_origin == "previous_frame"
        hn, rn = norms["human"], norms["robot"]
        self.h_mean, self.h_std = hn.mean["human"].astype(np.float64), hn.std["human"].astype(np.float64)
        self.r_mean, self.r_std = rn.mean["robot"].astype(np.float64), rn.std["robot"].astype(np.float64)
        self.h_cell = _Cell(models.dynamics.rnn.rnn)
        self.r_cell = _Cell(models.embodiment.rnn.rnn)
        self.d_head = _Head(models.dynamics.d_head)
        self.zr_head = _Head(models.embodiment.z_head)
        self.r_dec = _linear_layers(models.robot.decoder)
        self.r_sigma = models.robot.log_obs_scale.exp().detach().numpy().astype(np.float64)
        self.Dh, self.Dr = models.dynamics.channels, models.embodiment.robot_channels
        self.U = models.embodiment.input_dim
        self.rng = np.random.default_rng(seed)
        self.reset()

    @classmethod
    def from_run(cls, run, **kw) -> "LeanPredictor":
        from inference.staged import load_models

        v, m, n = load_models(run)
        return cls(m, v, n, **kw)

    def reset(self) -> None:
        """Back to ``h_0 = f(0, 0)``, before any frame."""
        self.h = self.h_cell(np.zeros((1, self.Dh)), self.h_cell.zeros(1))
        self.r = self.r_cell(np.zeros((1, self.Dr + self.U)), self.r_cell.zeros(1))
        self.last_r = np.zeros((1, self.Dr))
        self.frames = 0

    def update(self, human, robot) -> None:
        """Consume one observed frame: ``human (9,)`` (model's representation), ``robot (7,)`` rad."""
        xh = ((np.asarray(human, np.float64) - self.h_mean) / self.h_std)[None]
        xr = ((np.asarray(robot, np.float64) - self.r_mean) / self.r_std)[None]
        if self.input == "dynamics":
            u = self.d_head(self.h_cell.hidden(self.h))[0]
            inp = np.concatenate([xr, u], -1)
        elif self.input == "human_raw":
            inp = np.concatenate([xr, xh], -1)
        else:
            inp = xr
        self.r = self.r_cell(inp, self.r)
        self.h = self.h_cell(xh, self.h)
        self.last_r = xr
        self.frames += 1

    def predict(self, n_samples: int = 0, *, obs_noise: bool = False) -> np.ndarray:
        """The next window in rad: ``(w, 7)`` from the means, or ``(S, w, 7)`` samples."""
        loc, scale = self.zr_head(self.r_cell.hidden(self.r))
        if n_samples:
            z = loc + scale * self.rng.standard_normal((n_samples, loc.shape[-1]))
        else:
            z = loc
        x = _mlp(self.r_dec, z).reshape(len(z), self.window, self.Dr)
        if self.relative:
            x = x + self.last_r[:, None]
        if n_samples and obs_noise:
            x = x + self.r_sigma * self.rng.standard_normal(x.shape)
        x = x * self.r_std + self.r_mean
        return x if n_samples else x[0]
