"""``ibg yumi check-kinematics PATH [--json]``: the robot model against recorded tool points."""
from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("yumi", help="the YuMi robot model", description="Checks of the project's YuMi model.")
    ysub = p.add_subparsers(dest="yumi_command", metavar="ACTION", required=True)
    ck = ysub.add_parser("check-kinematics", help="forward kinematics of recorded joints vs recorded tool points",
                         description="Forward kinematics of every recorded right-arm joint vector of a raw YuMi "
                                     "folder (r2/*.csv) against the logged tool point R-CART1..3.")
    ck.add_argument("path", metavar="PATH", help="raw YuMi folder (buetepage_raw/hr), its r2/ folder or one CSV")
    ck.add_argument("--json", action="store_true", help='print {"frames", "median_m", "p95_m", ...} as JSON')
    ck.set_defaults(func=cmd_check)


def cmd_check(args: argparse.Namespace) -> int:
    from recordings.kinematics_check import check_kinematics

    res = check_kinematics(args.path)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"{res['frames']} frames: median {res['median_m'] * 1000:.3f} mm, "
              f"95th percentile {res['p95_m'] * 1000:.3f} mm, max {res['max_m'] * 1000:.1f} mm")
        for name, r in res["files"].items():
            print(f"  {name}: {r['frames']} frames, median {r['median_m'] * 1000:.3f} mm, "
                  f"p95 {r['p95_m'] * 1000:.3f} mm, max {r['max_m'] * 1000:.1f} mm")
    return 0
