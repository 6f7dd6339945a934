"""``sorl collect``: episodes of a named policy written to a Minari dataset (sorl.datasets), the
data ``survival.pretrain`` starts D from."""

from __future__ import annotations

import json

import numpy as np

from sorl.cli.common import Parser


def collect_main(argv: list[str]) -> int:
    from sorl import api, datasets
    from sorl.cli.train import _kv

    p = Parser(prog="sorl collect", description=__doc__)
    p.add_argument("--out", required=True, help="the dataset's directory (must not exist)")
    p.add_argument("--env", default="sorl/TorcsLaneKeeping-v0",
                   help="Gymnasium id (default: %(default)s)")  # fmt: skip
    p.add_argument("--env-kwargs", nargs="*", default=[], metavar="KEY=VALUE",
                   help="keyword arguments for gymnasium.make, TOML values")  # fmt: skip
    p.add_argument("--policy", choices=datasets.POLICIES, default="random",
                   help="uniform random actions, TORCS's noisy proportional lane keeper, or a "
                        "trained agent's exploring policy (--checkpoint)")  # fmt: skip
    p.add_argument("--checkpoint", default="", help="run directory or .pkl of --policy checkpoint")
    p.add_argument("--noise", type=float, default=0.1,
                   help="std of pcontroller's Gaussian action noise (default: %(default)s)")
    p.add_argument("--speeds", default=f"{datasets.SPEEDS[0]:g},{datasets.SPEEDS[1]:g}",
                   metavar="LOW,HIGH",
                   help="pcontroller's target speed in km/h, drawn per episode (default: "
                        "%(default)s: laps and crashes on the lineage's setting)")  # fmt: skip
    p.add_argument("--episodes", type=int, default=50, help="episodes (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="reset seed of the first episode")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    ns = p.parse_args(argv)
    try:
        lo, hi = (float(x) for x in ns.speeds.split(","))
    except ValueError:
        p.error(f"--speeds must be LOW,HIGH in km/h (e.g. 60,140), got {ns.speeds!r}")
    env = api.make_env(ns.env, **_kv(ns.env_kwargs))
    try:
        policy = datasets.make_policy(ns.policy, env, np.random.default_rng(ns.seed),
                                      ns.checkpoint, ns.noise, (lo, hi))  # fmt: skip
        out = datasets.collect(env, policy, ns.episodes, ns.out, seed=ns.seed,
                               name=ns.policy, progress=not ns.no_progress)  # fmt: skip
    finally:
        env.close()
    print(json.dumps(out))
    return 0
