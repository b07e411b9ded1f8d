"""Methods acting as policies in the closed loop (LeRobot's interface: ``reset``, ``select_action``).

:class:`MethodPolicy` turns any method of the one interface (a trained run's
:class:`~inference.predictor.ChainPredictor`, a baseline or a floor) into a policy of
:class:`~simulation.env.HumanRobotEnv`. Per step it

1. screens the tracker's human frame (:class:`~simulation.sensor.HumanGuard`) and puts it
   into the method's human representation, causally (shoulder frame from the first frame,
   arm scale from the first frames: :class:`recordings.transforms.OnlineHumanFrame`);
2. lets the method observe it with the simulator's joint readings;
3. predicts the robot's next frames and commands the next one, by one of the
   execution modes (:data:`EXECUTIONS`):

   * ``receding`` -- the first frame of the newest predicted window (predict again next step);
   * ``ensemble`` -- temporal ensembling (as ACT executes its action chunks): the command
     for ``t+1`` averages what every window still covering ``t+1`` predicted for it,
     weighted ``exp(-m * age)`` (``age`` in steps; ``m = ensemble_m``), which smooths the
     switch from one window to the next;
   * ``chunk`` -- execute the first ``chunk_frames`` frames of a window one by one (the
     method still observes every frame), then decode a new window: the window is what the
     model predicts in one piece, not the first frame of a new guess at every step.

**Priming** (``prime_frames = P > 0``): before its first command the method consumes the
first present frame (person and robot) ``P`` extra times, as if both had stood still that
long before the episode: a recurrent model starts from a settled state instead of its zero
state, whose first windows otherwise swing away from the start pose.

Like an agent of any RL framework, the policy keeps its actions inside the action space:
a command beyond the robot's declared position limits is clipped to them before it is sent
(and counted, ``beyond_limits``: how often the method itself asked for too much). The
safety filter behind it stays the guarantee.

**Feedback** (what the method reads as the robot's own past): ``"readings"`` -- the
simulator's joint readings (the measured arm); ``"commands"`` -- the policy's own previous
command (an efference copy: what it asked the arm to do, after its limits), the readings
used only before the first command. A model anchored on its last observed frame
(``model.anchor_frames``) carries the difference between what it observed and what it
predicted into its next command; fed readings that come back late (a real arm's actuation
delay, :class:`~simulation.env.HumanRobotEnv`'s ``actuation_delay``) that difference is
the delay's, and the loop oscillates. Fed its commands, the model's loop does not see the
delay (nor, then, what the safety filter changed: the filter stays the guarantee).

With ``samples = S`` a model commands posterior-predictive path ``sample_index`` of ``S``
(one coherent behaviour: its latent draws are kept for the whole episode) instead of the
mean. Only methods that are told the gesture (the ``gesture_mean`` floor) receive it.
"""
from __future__ import annotations

import numpy as np

from pgm.kernels import njit

from .sensor import HumanGuard

EXECUTIONS = ("receding", "ensemble", "chunk")
#: what the method reads as the robot's past (module doc)
FEEDBACKS = ("readings", "commands")


@njit(cache=True, nogil=True, error_model="numpy")
def _within(cmd, lower, upper):
    """``cmd (Dr,)`` clipped to ``[lower, upper]`` (``np.minimum(np.maximum(cmd, lower), upper)``'s
    values: NaN stays NaN) and whether any value changed; one compiled call in every step
    instead of four array operations."""
    out = np.empty(cmd.shape[0])
    beyond = False
    for j in range(cmd.shape[0]):
        c = cmd[j]
        o = lower[j] if c < lower[j] else c
        o = upper[j] if o > upper[j] else o
        out[j] = o
        if o != c:
            beyond = True
    return out, beyond


class MethodPolicy:
    """A method as a closed-loop policy.

    Args:
        method: any object of the method interface (``reset``/``observe``/``predict``).
        representation: the method's online human representation (``None``: identity).
        guard: the human-stream screen (default :class:`HumanGuard` at ``rate_hz``).
        execution, ensemble_m, chunk_frames: see the module doc (``chunk_frames`` default: the window).
        prime_frames: extra observations of the first present frame before the first command (module doc).
        assist: a :class:`~simulation.assist.ReachAssist` correcting each command near the person's hand
            (before the limits; ``None``: off).
        samples, sample_index: command posterior-predictive path ``sample_index`` of ``samples``.
        feedback: ``"readings"`` or ``"commands"`` (:data:`FEEDBACKS`, module doc).
    """

    def __init__(self, method, *, representation=None, guard: HumanGuard | None = None, rate_hz: float = 40.0,
                 execution: str = "receding", ensemble_m: float = 0.1, samples: int = 0, sample_index: int = 0,
                 window: int | None = None, limits=None, chunk_frames: int | None = None, prime_frames: int = 0,
                 assist=None, feedback: str = "readings"):
        if execution not in EXECUTIONS:
            raise ValueError(f"execution must be one of {EXECUTIONS}, got {execution!r}")
        if feedback not in FEEDBACKS:
            raise ValueError(f"feedback must be one of {FEEDBACKS}, got {feedback!r}")
        self.feedback = feedback
        if samples < 0 or (samples and not 0 <= sample_index < samples):
            raise ValueError(f"sample_index must be in 0..samples-1 (samples={samples}), got {sample_index}")
        if samples and not getattr(method, "samples", False):
            raise ValueError(f"method {method.name!r} draws no posterior-predictive samples")
        self.method, self.name = method, method.name
        self.rep = representation
        self.guard = guard or HumanGuard(rate_hz=rate_hz)
        self.execution, self.m = execution, float(ensemble_m)
        if prime_frames < 0:
            raise ValueError(f"prime_frames must be >= 0, got {prime_frames}")
        self.prime = int(prime_frames)
        self.assist = assist
        self.samples, self.k = samples, sample_index
        self.window = window or getattr(method, "window", 10)
        self.chunk = int(chunk_frames or self.window)
        if not 1 <= self.chunk <= self.window:
            raise ValueError(f"chunk_frames must be in 1..{self.window} (the window), got {chunk_frames}")
        self._fast = hasattr(method, "next_window")
        if limits is None:
            from robot.safety import SafetyLimits

            limits = SafetyLimits.default()
        self.lower, self.upper = np.asarray(limits.lower, float), np.asarray(limits.upper, float)

    def reset(self, *, action: str | None = None, seed: int = 0) -> None:
        """A new episode; ``action`` reaches only a method told the gesture."""
        self.method.reset(action=action if getattr(self.method, "told_gesture", False) else None, seed=seed)
        self.guard.reset()
        if self.rep is not None:
            self.rep.reset()
        self._windows: list[tuple[int, np.ndarray]] = []     # (step predicted, (w, 7) window)
        self._current, self._next = None, 0                  # chunk: the window being executed, its next frame
        self.t = 0
        self._sent = None                                    # the previous command (feedback "commands")
        self.beyond_limits = 0
        self._primed = not self.prime
        if self.assist is not None:
            self.assist.reset()

    @property
    def primed(self) -> bool:
        """Whether the model has consumed its priming frames (``prime_frames``) this episode."""
        return self._primed

    def _window(self, horizon: int) -> np.ndarray:
        if self._fast:      # a sampled path: only the commanded one is decoded (the same window)
            return self.method.next_window(samples=self.samples, path=self.k) if self.samples else self.method.next_window()
        out = self.method.predict(horizon, samples=self.samples)
        return out["robot_samples"][self.k] if self.samples else out["robot"]

    def select_action(self, obs: dict) -> np.ndarray:
        """The command for the next frame (rad) from the tracker's frame and the joint readings
        (with ``feedback = "commands"``: the previous command in their place, after the first)."""
        if self._sent is not None:
            obs = {**obs, "robot": self._sent}
        cmd = self._command(obs)
        if self.assist is not None:
            cmd = self.assist(obs["human"], cmd)
        out, beyond = _within(np.asarray(cmd, float), self.lower, self.upper)
        self.beyond_limits += int(beyond)
        if self.feedback == "commands":
            self._sent = out.copy()
        return out

    def _command(self, obs: dict) -> np.ndarray:
        frame = self.guard(obs["human"])
        if frame is not None and self.rep is not None:
            frame = self.rep(frame)
        if self.assist is not None:       # its gate (if any) reads the person as the method does
            self.assist.observe(frame)
        if not self._primed and frame is not None:     # the first present frame, held as if standing still
            h = np.broadcast_to(np.asarray(frame, float), (self.prime, len(frame)))
            r = np.broadcast_to(np.asarray(obs["robot"], float), (self.prime, len(obs["robot"])))
            if hasattr(self.method, "observe_many"):     # priming frames: the interaction clock does not tick
                self.method.observe_many(h, r, tick=False)
            else:
                for a, b in zip(h, r):
                    self.method.observe(a, b)
            self._primed = True
        self.method.observe(frame, obs["robot"])
        self.t += 1
        if self.execution == "chunk":
            if self._current is None or self._next >= self.chunk:
                self._current, self._next = np.asarray(self._window(self.window), float), 0
            self._next += 1
            return self._current[self._next - 1]
        horizon = 1 if self.execution == "receding" else self.window
        win = self._window(horizon)
        if self.execution == "receding":
            return np.asarray(win[0], float)
        self._windows = [(s, w) for s, w in self._windows if self.t - s < len(w)] + [(self.t, np.asarray(win, float))]
        num, den = 0.0, 0.0
        for s, w in self._windows:      # window predicted at step s covers steps s .. s + w - 1
            age = self.t - s
            wt = np.exp(-self.m * age)
            num = num + wt * w[age]
            den += wt
        return num / den


#: what may hold the reach assist back (``[loop] reach_gate``)
REACH_GATES = ("none", "recognised")


def loop_calibration(run) -> tuple[object, str | None]:
    """The post-hoc calibration a trained run's predictive carries in the loop, and which:
    ``RUN/calibration_loop.json`` (``"closed_loop"``), else ``RUN/calibration.json``
    (``"open_loop"``), else ``(None, None)``."""
    if run.loop_calibration is not None:
        return run.loop_calibration, "closed_loop"
    if run.calibration is not None:
        return run.calibration, "open_loop"
    return None, None


def run_policy(run, *, calibrated: bool = True, rate_hz: float | None = None, execution: str | None = None,
               ensemble_m: float | None = None, chunk_frames: int | None = None, samples: int = 0,
               sample_index: int = 0, seed: int | None = None, prime_frames: int | None = None,
               reach_radius_m: float | None = None, reach_gate: str | None = None,
               placement=None, feedback: str | None = None) -> MethodPolicy:
    """A trained run (:class:`~inference.trained.TrainedRun`) as a closed-loop policy: its numpy
    predictor (with :func:`loop_calibration`, or the model's own predictive with
    ``calibrated=False``), its online human representation, and its ``[loop]`` declaration
    wherever ``execution`` / ``ensemble_m`` / ``chunk_frames`` / ``prime_frames`` / ``reach_radius_m`` are
    not given (``feedback``: the run's ``[loop] feedback``; the predictor anchored by ``[loop] anchor_frames`` where it is
    set, else by ``model.anchor_frames``); with a reach radius > 0 a :class:`~simulation.assist.ReachAssist` (``[loop] reach_gain``,
    ``reach_max_step_rad``, ``reach_budget_s``; the tracker-to-robot ``placement``, default the scene's)
    corrects the commands near the hand (``reach_target_m`` from the wrist at most); ``reach_gate`` (default the run's ``[loop] reach_gate``):
    ``"recognised"`` lets it act only while a gesture recogniser fitted on the run's training people
    names a gesture that greets by touching, ``"none"`` always. A list of runs
    acts as one method, the mean of their predictors (:class:`~inference.ensemble.EnsemblePredictor`;
    the first run's representation and ``[loop]``); so does an ensemble run (``members = K``)."""
    runs = list(run) if isinstance(run, (list, tuple)) else [run]
    runs = [m for r in runs for m in r.member_runs]      # an ensemble run acts through its members
    kw = {"anchor_frames": runs[0].variant.loop_anchor_frames, **({} if seed is None else {"seed": seed})}

    def predictor(r):
        return r.predictor(backend="numpy", calibration=loop_calibration(r)[0] if calibrated else None, **kw)

    if len(runs) > 1:
        from inference.ensemble import ensemble_of_runs

        method = ensemble_of_runs(runs, predictor=predictor)
    else:
        method = predictor(runs[0])
    run = runs[0]
    loop = run.variant.loop
    radius = loop.reach_radius_m if reach_radius_m is None else reach_radius_m
    if radius < 0:
        raise ValueError(f"reach_radius_m must be >= 0 (0: off), got {radius}")
    assist = None
    if radius > 0:
        from .assist import ReachAssist

        budget = (max(1, int(round(loop.reach_budget_s * (rate_hz or run.rate_hz)))) if loop.reach_budget_s > 0
                  else None)      # a positive budget is at least one step, never "no limit"
        gate_kind = loop.reach_gate if reach_gate is None else reach_gate
        if gate_kind not in REACH_GATES:
            raise ValueError(f"reach_gate must be one of {REACH_GATES}, got {gate_kind!r}")
        gate = None
        if gate_kind == "recognised":
            from evaluation.baselines.recognise import GestureRecogniser

            gate = GestureRecogniser().fit(run.training_trials())
        assist = ReachAssist(radius_m=radius, gain=loop.reach_gain, max_step_rad=loop.reach_max_step_rad,
                             placement=placement, budget_steps=budget, gate=gate, target_m=loop.reach_target_m)
    return MethodPolicy(method, assist=assist,
                        representation=run.online_representation(), rate_hz=rate_hz or run.rate_hz,
                        execution=execution or loop.execution,
                        ensemble_m=loop.ensemble_m if ensemble_m is None else ensemble_m,
                        samples=samples, sample_index=sample_index, window=run.variant.window,
                        chunk_frames=chunk_frames or loop.chunk_frames or None,
                        prime_frames=loop.prime_frames if prime_frames is None else prime_frames,
                        feedback=loop.feedback if feedback is None else feedback)
