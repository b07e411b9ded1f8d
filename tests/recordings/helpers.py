"""Small in-memory recordings for unit tests."""
import numpy as np

import recordings as R


def make_rec(T=50, action="hand_wave", trial=0, rate=40.0, seed=0, streams=("human", "partner"), split=None):
    rng = np.random.default_rng(seed)
    data = {s: rng.normal(size=(T, 9)).astype(np.float32) for s in streams}
    return R.Recording(streams=data, channels={s: R.HUMAN_CHANNELS for s in streams},
                       units={s: "m" for s in streams}, rate_hz=rate, action=action,
                       active=np.arange(T) < T - 5, trial=trial, split=split)


def make_dataset(per_action=5, seed=0, lengths=(40, 60)):
    rng = np.random.default_rng(seed)
    recs, k = [], 0
    for a in R.ACTIONS:
        for _ in range(per_action):
            recs.append(make_rec(T=int(rng.integers(*lengths)), action=a, trial=k, seed=k))
            k += 1
    return R.InteractionDataset(recs, name="test")
