"""Upper bound on any controller's success under action noise, per env (training/noise_bound.py).

    python scripts/noise_bound.py [--envs WheeledBicycle,ArticulatedUGV] [--noise 0.02] [--seeds 5] [--draws 200]

Per env: the reference plans of ``--seeds`` episodes (seeds from ``--seed``,
as ``trackleg evaluate`` plans them), from each final state ``--draws``
control steps with the holding control plus the noise; the fraction that
ends at rest bounds every controller's chance to be at rest after a noisy
step, and the chance of ``hold_steps`` such steps in a row within the 1 s at
the goal bounds its success.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from trackleg_gym.envs import ENV_IDS
from training.noise_bound import noise_bound


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", default=",".join(i.split("/")[1][:-3] for i in ENV_IDS))
    ap.add_argument("--noise", type=float, default=0.02)
    ap.add_argument("--seed", type=int, default=100_000)
    ap.add_argument("--seeds", type=int, default=5, help="episodes (rest states) per env")
    ap.add_argument("--draws", type=int, default=200, help="noisy steps per rest state")
    ap.add_argument("--json", default=None, help="also write the bounds here")
    a = ap.parse_args(argv)
    out = []
    for name in a.envs.split(","):
        t0 = time.perf_counter()
        b = noise_bound(f"TrackLeg/{name}-v0", a.noise, range(a.seed, a.seed + a.seeds), a.draws)
        print(b.line() + f" [{time.perf_counter() - t0:.0f} s]", flush=True)
        out.append(b.__dict__)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
