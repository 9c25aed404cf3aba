"""Write a synthetic highway scene set in the track format (docs/tracks.md), for `--dataset tracks`.

The scenes are synthetic, not recorded driving: platoons of IDM car-followers on a straight
multi-lane road, no lane changes (``followme_plugins.datasets.synthetic.highway_tracks``).

    python examples/highway_tracks.py data/highway [--seed 0] [--recordings 6 2 2] [--duration 120] [--lanes 3] [--vehicles 8]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from followme_plugins.datasets.synthetic import write_highway_tracks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--recordings", type=int, nargs=3, default=(6, 2, 2), metavar=("TRAIN", "VAL", "TEST"))
    parser.add_argument("--duration", type=float, default=120.0, help="seconds per recording")
    parser.add_argument("--lanes", type=int, default=3)
    parser.add_argument("--vehicles", type=int, default=8, help="vehicles per lane")
    args = parser.parse_args()
    write_highway_tracks(args.out, args.seed, args.recordings, duration_s=args.duration, lanes=args.lanes, vehicles_per_lane=args.vehicles)
    print(f"wrote {sum(args.recordings)} synthetic highway recordings to {args.out}/{{train,val,test}}")


if __name__ == "__main__":
    main()
