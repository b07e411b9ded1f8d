"""``ibg data info PATH`` and ``ibg data synth --out FILE.npz``."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from recordings import FORMATS, load, save_hhi, save_hri
from recordings.frames import DEFAULT_MAX_GAP
from recordings.info import format_summary, summarise
from recordings.synthetic import SynthConfig, synth_human_human, synth_human_robot


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="inspect recordings and synthesise gestures",
                       description="Inspect interaction recordings and synthesise gesture data.")
    dsub = p.add_subparsers(dest="data_command", metavar="ACTION", required=True)

    info = dsub.add_parser("info", help="summarise a recording file or folder",
                           description="Summarise a recording file or folder: trials per action, "
                                       "durations, rate, channels with ranges, missing frames.")
    info.add_argument("path", metavar="PATH", help="an .npz file or a raw YuMi folder")
    add_load_options(info)
    info.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    info.set_defaults(func=cmd_info)

    synth = dsub.add_parser("synth", help="write a seeded synthetic gesture data set",
                            description="Write a seeded synthetic data set that the importers read back.")
    synth.add_argument("--out", required=True, metavar="FILE.npz", help="output file (written atomically)")
    synth.add_argument("--kind", choices=["hhi", "hri"], default="hhi",
                       help="hhi: human-human (default); hri: a human and the YuMi follower from simulated "
                            "kinesthetic teaching, in the buetepage_hri format (40 Hz)")
    synth.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    synth.add_argument("--scale", type=float, default=1.0,
                       help="multiply the paper's trial counts per gesture (default 1.0)")
    synth.add_argument("--rate", type=float, default=40.0, help="frame rate in Hz (default 40)")
    synth.set_defaults(func=cmd_synth)


def add_load_options(p: argparse.ArgumentParser) -> None:
    """Options shared by every command that reads recordings."""
    p.add_argument("--format", choices=FORMATS, default=None, help="override the detected format")
    p.add_argument("--allow-pickle", action="store_true",
                   help="allow the object-array .npz layout (loading a pickle runs code: trusted files only)")
    p.add_argument("--max-gap", type=int, default=DEFAULT_MAX_GAP,
                   help=f"longest run of missing frames to interpolate (default {DEFAULT_MAX_GAP})")


def load_from_args(path: str, args: argparse.Namespace):
    return load(path, format=args.format, allow_pickle=args.allow_pickle, max_gap=args.max_gap)


def cmd_info(args: argparse.Namespace) -> int:
    ds = load_from_args(args.path, args)
    s = summarise(ds)
    print(json.dumps(s) if args.json else format_summary(s))
    return 0


def cmd_synth(args: argparse.Namespace) -> int:
    if args.scale <= 0:
        raise SystemExit(f"ibg data synth: error: --scale must be positive, got {args.scale}")
    if args.kind == "hri":
        if args.rate != 40.0:
            raise SystemExit("ibg data synth: error: --kind hri is generated at 40 Hz (the YuMi's rate); "
                             "resample it afterwards if needed")
        ds = synth_human_robot(seed=args.seed, scale=args.scale)
        out = save_hri(ds, Path(args.out))
        print(f"wrote {len(ds)} synthetic human-robot trials ({ds.n_frames} frames at 40 Hz) to {out}")
        return 0
    ds = synth_human_human(seed=args.seed, scale=args.scale, config=SynthConfig(rate_hz=args.rate))
    out = save_hhi(ds, Path(args.out))
    print(f"wrote {len(ds)} synthetic human-human trials ({ds.n_frames} frames at {args.rate:g} Hz) to {out}")
    return 0
