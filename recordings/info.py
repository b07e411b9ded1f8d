"""Readable and machine-readable summaries of a dataset (``ibg data info``)."""
from __future__ import annotations

from collections import Counter


from .dataset import InteractionDataset
from .recording import AGENT_NAMES


def summarise(ds: InteractionDataset) -> dict:
    """Summary dict: ``trials``, ``frames``, ``rate_hz``, ``actions``, ``agents``, ``streams``,
    ``duration_s`` (``min``/``max``/per action), ``ranges`` (stream -> channel -> [min, max]),
    ``active_frames``, ``splits`` and ``missing_frames`` (frames interpolated on import)."""
    recs = list(ds)
    rates = sorted({r.rate_hz for r in recs})
    durations = [r.duration_s for r in recs]
    streams: dict[str, list[str]] = {}
    units: dict[str, str] = {}
    ranges: dict[str, dict[str, list[float]]] = {}
    for r in recs:
        for name, arr in r.streams.items():
            streams.setdefault(name, list(r.channels[name]))
            units.setdefault(name, r.units[name])
            lo, hi = arr.min(0), arr.max(0)
            rng = ranges.setdefault(name, {c: [float("inf"), float("-inf")] for c in r.channels[name]})
            for c, a, b in zip(r.channels[name], lo, hi):
                rng[c] = [min(rng[c][0], float(a)), max(rng[c][1], float(b))]
    per_action: dict[str, dict] = {}
    for action in sorted({r.action for r in recs}):
        d = [r.duration_s for r in recs if r.action == action]
        per_action[action] = {"trials": len(d), "min": round(min(d), 3), "max": round(max(d), 3)}
    return {
        "name": ds.name,
        "trials": len(recs),
        "frames": int(sum(r.n_frames for r in recs)),
        "active_frames": int(sum(int(r.active.sum()) for r in recs)),
        "rate_hz": rates[0] if len(rates) == 1 else rates,
        "actions": dict(sorted(Counter(r.action for r in recs).items())),
        "agents": {k: v for k, v in streams.items() if k in AGENT_NAMES},
        "streams": streams,
        "units": units,
        "duration_s": {"min": round(min(durations), 3) if durations else None,
                       "max": round(max(durations), 3) if durations else None,
                       "per_action": per_action},
        "splits": dict(sorted(Counter(r.split or "none" for r in recs).items())),
        "ranges": ranges,
        "missing_frames": int(sum(int(r.meta.get("interpolated_frames", 0)) for r in recs)),
    }


def format_summary(s: dict) -> str:
    """Human-readable text of :func:`summarise`'s dict."""
    lines = [f"{s['name']}",
             f"  {s['trials']} trials, {s['frames']} frames ({s['active_frames']} active) at {s['rate_hz']} Hz",
             f"  duration {s['duration_s']['min']} .. {s['duration_s']['max']} s",
             f"  missing frames interpolated on import: {s['missing_frames']}",
             "  splits: " + ", ".join(f"{k} {v}" for k, v in s["splits"].items()),
             "  trials per action:"]
    for a, d in s["duration_s"]["per_action"].items():
        lines.append(f"    {a:<11} {d['trials']:>3} trials, {d['min']:.2f} .. {d['max']:.2f} s")
    for name, chans in s["streams"].items():
        kind = "agent" if name in s["agents"] else "aux"
        lines.append(f"  {kind} '{name}' ({len(chans)} channels, {s['units'][name]}):")
        for c in chans:
            lo, hi = s["ranges"][name][c]
            lines.append(f"    {c:<28} {lo:>9.4f} .. {hi:>9.4f}")
    return "\n".join(lines)
