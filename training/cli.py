"""``trackleg demos``, ``trackleg train bc|dagger|ppo|sac``, ``trackleg evaluate`` and ``trackleg pipeline``."""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["register", "register_policy_loader"]


def _expert(args):
    from .experts import ExpertSettings

    return ExpertSettings(nodes=getattr(args, "nodes", None),
                          transcription=getattr(args, "transcription", "trapezoid"),
                          track_nodes=getattr(args, "track_nodes", None))


def _demos(args) -> int:
    from .demos import DemoConfig, generate

    cfg = DemoConfig(args.env_id, expert=_expert(args), lookahead=tuple(args.lookahead),
                     reference_hold=args.reference_hold)
    if args.format == "minari":  # before the work: Minari there, the id free
        from .dataset import check_minari_target, default_minari_id

        check_minari_target(args.dataset_id or default_minari_id(args.env_id))
    try:
        rep = generate(args.env_id, args.episodes, args.out, seed=args.seed, workers=args.workers,
                       executor=args.executor, progress=not args.no_progress, config=cfg)
    except KeyboardInterrupt:
        print(f"interrupted: the episodes written so far are in {args.out}; run the same command "
              f"again to resume", file=sys.stderr)
        return 130
    print(f"{rep.out}: {rep.written} written, {rep.skipped} already there, {len(rep.failed)} failed plans "
          f"in {rep.seconds:.1f} s")
    for s, st in rep.failed[:10]:
        print(f"  seed {s}: {st}")
    if args.format == "minari":
        from .dataset import default_minari_id, export_minari

        did = args.dataset_id or default_minari_id(args.env_id)
        mds = export_minari(args.out, did)
        print(f"Minari dataset {did}: {mds.total_episodes} episodes, {mds.total_steps} steps "
              f"(minari.load_dataset({did!r}))")
    return 0


def _bc_config(args):
    from .bc import BCConfig
    from .policy import parse_hidden

    return BCConfig(hidden=parse_hidden(args.hidden), steps=args.steps, batch_size=args.batch_size,
                    lr=args.lr, seed=args.seed)


def _check_env(args, ds) -> None:
    if ds.meta.env_id != args.env_id:
        raise ValueError(f"--demos {args.demos} holds {ds.meta.env_id} demos, not {args.env_id}")


def _train_bc(args) -> int:
    from .bc import train_bc_on_demos
    from .dataset import load_demos

    ds = load_demos(args.demos)
    _check_env(args, ds)
    pol, h = train_bc_on_demos(ds, _bc_config(args), progress=not args.no_progress)
    pol.save(args.out)
    print(f"{args.out}: {pol}; train loss {h.train_loss[0]:.3g} -> {h.train_loss[-1]:.3g}, "
          f"validation {h.val_loss[-1]:.3g}")
    return 0


def _tvlqr_weights(text):
    from .baselines import TVLQRWeights

    if text is None:
        return TVLQRWeights()
    try:
        vals = [float(x) for x in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 4 or not all(v > 0 for v in vals):
        raise ValueError(f"--tvlqr-weights {text!r}: need four positive numbers POS,ANGLE,VEL,EFFORT")
    return TVLQRWeights(*vals)


def _train_dagger(args) -> int:
    from .dagger import DaggerConfig, train_dagger
    from .dataset import load_demos
    from .policy import load_policy

    ds = load_demos(args.demos)
    _check_env(args, ds)
    cfg = DaggerConfig(iterations=args.iterations, rollouts=args.rollouts, relabel_every=args.relabel_every,
                       relabel=args.relabel, onpolicy_weight=args.onpolicy_weight,
                       learner_first=args.learner_first,
                       beta0=args.beta0, noise=args.noise, mode="dart" if args.dart else "dagger",
                       bc=_bc_config(args), retrain_steps=args.retrain_steps, workers=args.workers,
                       expert=_expert(args), final_steps=args.final_steps, save_samples=args.save_samples,
                       tvlqr=_tvlqr_weights(args.tvlqr_weights), fresh_rounds=args.fresh_rounds)
    init = load_policy(args.init) if args.init else None
    import logging

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    pol, h = train_dagger(ds, cfg, policy=init, progress=not args.no_progress)
    pol.save(args.out)
    for r in h.rounds:
        print("  " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items()))
    print(f"{args.out}: {pol}")
    return 0


def _train_rl(args) -> int:
    from .rl import RLConfig, progress_bar_available, sb3_path, train_rl

    init = args.rl_init or ("bc" if args.bc else "none")
    cfg = RLConfig(algo=args.algo, timesteps=args.timesteps, num_envs=args.num_envs, init=init,
                   residual_scale=args.residual_scale, seed=args.seed, learning_rate=args.lr,
                   **({"anchor": args.anchor, "target_kl": args.target_kl} if args.algo == "ppo" else {}))
    if not args.no_progress and not progress_bar_available():
        print("(no progress bar: it needs tqdm and rich; pip install 'trackleg-gym[training]')", file=sys.stderr)
    zpath = sb3_path(args.out)
    pol, info = train_rl(args.env_id, args.demos, cfg, bc_policy=args.bc, progress=not args.no_progress,
                         save_sb3=zpath, resume=args.resume, tensorboard=args.tensorboard,
                         log_every=args.log_every)
    pol.save(args.out)
    print(f"{args.out}: {pol}; {json.dumps(info)}")
    print(f"{zpath}: stable-baselines3 {args.algo.upper()} model ({args.algo.upper()}.load; --resume {zpath})")
    return 0


def _evaluate(args) -> int:
    from .demos import DEFAULT_LOOKAHEAD, tracking_env_kwargs
    from .evaluate import evaluate, write_json

    kw = (tracking_env_kwargs(DEFAULT_LOOKAHEAD, reference_hold=args.reference_hold)
          if args.reference_hold is not None else None)
    from .mpc import MPCSettings

    mpc = MPCSettings(kind=args.mpc_kind, nodes=args.mpc_nodes, max_iter=args.mpc_max_iter)
    rep = evaluate(args.env_id, args.controller, episodes=args.episodes, seed=args.seed, workers=args.workers,
                   env_kwargs=kw,
                   expert=_expert(args), plot=args.plot, gif=args.gif, progress=not args.no_progress,
                   noise=args.noise, mpc=mpc, noise_during=args.noise_during)
    print(rep.summary())
    for k, v in rep.files.items():
        print(f"  {k}: {v}")
    if args.json:
        write_json(rep, args.json)
        print(f"  json: {args.json}")
    return 0


def _pipeline(args) -> int:
    from .pipeline import config_for, run

    hidden = tuple(int(h) for h in args.hidden.split(",")) if args.hidden else None
    cfg = config_for(args.env_id, demos=args.episodes, bc_steps=args.bc_steps, hidden=hidden,
                     dagger_iterations=args.dagger_iterations, dagger_rollouts=args.dagger_rollouts,
                     relabel=args.relabel, noise=args.noise, final_steps=args.final_steps,
                     fresh_rounds=args.fresh_rounds, select_best=args.select_best,
                     eval_episodes=args.eval_episodes, val_episodes=args.val_episodes,
                     baselines=None if args.baselines is None else
                     tuple(b for b in args.baselines.split(",") if b and b != "none"))
    run(args.out, env_id=args.env_id, config=cfg, seed=args.seed, workers=args.workers,
        progress=not args.no_progress)
    return 0


def _common(p, seed_default=0):
    p.add_argument("--seed", type=int, default=seed_default, help="first seed (default %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _planner_args(p):
    p.add_argument("--nodes", type=int, default=None, help="planner nodes of a full plan (default: per env)")
    p.add_argument("--transcription", default="trapezoid", choices=("trapezoid", "hermite-simpson"),
                   help="collocation rule of the expert's plans (default %(default)s)")


def _default(cls, name: str):
    """The default of the config dataclass ``cls``'s field ``name``: the CLI
    declares no default of its own beside the config's."""
    import dataclasses

    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            return f.default_factory()  # type: ignore[misc]
    raise AttributeError(f"{cls.__name__} has no field {name!r}")


def _bc_args(p):
    from .bc import BCConfig

    p.add_argument("--steps", type=int, default=_default(BCConfig, "steps"),
                   help="gradient steps (default %(default)s)")
    p.add_argument("--hidden", default=",".join(map(str, _default(BCConfig, "hidden"))),
                   help="hidden widths (default %(default)s)")
    p.add_argument("--batch-size", type=int, default=_default(BCConfig, "batch_size"),
                   help="samples per gradient step (default %(default)s)")
    p.add_argument("--lr", type=float, default=_default(BCConfig, "lr"),
                   help="Adam learning rate (default %(default)s)")


def register_policy_loader() -> None:
    """Let the env renderer (``trackleg render ENV --policy FILE``) read policy files."""
    from trackleg_gym.envs.cli import set_policy_loader

    def load_policy(*args, **kwargs):  # torch (under .policy) only when a policy is read
        from .policy import load_policy

        return load_policy(*args, **kwargs)

    set_policy_loader(load_policy)


def register(subparsers) -> None:
    """Add ``demos``, ``train`` (bc, dagger, ppo, sac), ``evaluate`` and ``pipeline`` to the ``trackleg`` command."""
    register_policy_loader()
    _register_demos(subparsers)
    t = _register_train(subparsers)
    _register_dagger(t)
    _register_rl(t)
    _register_evaluate(subparsers)
    _register_pipeline(subparsers)


def _register_demos(subparsers) -> None:
    p = subparsers.add_parser("demos", help="plan expert demonstrations into a dataset",
                              description="Draw N goals from ENV_ID (seeds S..S+N-1), plan each with the "
                                          "collocation planner, replay the plan's actions through the "
                                          "tracking env and store what it returns (observations, rewards, "
                                          "terminations, truncations, infos) with the plan, one .npz per "
                                          "seed with its checksum in manifest.jsonl (resumable; damaged "
                                          "files are made again).")
    p.add_argument("env_id", help="a TrackLeg env id, e.g. TrackLeg/TrackedEllipse-v0")
    p.add_argument("--episodes", type=int, required=True, help="number of episodes (seeds S..S+N-1)")
    p.add_argument("--out", required=True, help="dataset directory (resumable: seeds already there are kept)")
    p.add_argument("--format", default="trackleg", choices=("trackleg", "minari"),
                   help="trackleg: the directory only; minari: also export it as a Minari dataset "
                        "(needs pip install 'trackleg-gym[minari]')")
    p.add_argument("--dataset-id", default=None,
                   help="Minari dataset id (default trackleg/<Name>/expert-v0)")
    p.add_argument("--workers", type=int, default=1, help="processes (default %(default)s)")
    p.add_argument("--executor", default="local", choices=("local", "ray"),
                   help="where the workers run: a local process pool or Ray (default %(default)s)")
    p.add_argument("--lookahead", type=int, nargs="+", default=[1, 5, 10],
                   help="tracking look-ahead steps (default 1 5 10)")
    p.add_argument("--reference-hold", type=float, default=1.0,
                   help="s the tracking episode goes on after the reference ends (default %(default)s); "
                        "policies and evaluation inherit it")
    _planner_args(p)
    _common(p)
    p.set_defaults(func=_demos)


def _register_train(subparsers):
    """``train`` and ``train bc``; returns the ``train`` subparsers for the other algorithms."""
    t = subparsers.add_parser("train", help="train a policy (bc, dagger, ppo, sac)",
                              description="Train a policy: behaviour cloning or DAgger on planner demos, "
                                          "or stable-baselines3 PPO/SAC (from scratch or from a BC policy).")
    ts = t.add_subparsers(dest="algo", metavar="ALGO")
    b = ts.add_parser("bc", help="behaviour cloning on demos",
                      description="Fit an MLP policy to the demos' (observation, action) pairs.")
    b.add_argument("env_id", help="the demos' env id, e.g. TrackLeg/TrackedEllipse-v0")
    b.add_argument("--demos", required=True, help="a demos directory (trackleg demos --out)")
    b.add_argument("--out", required=True, help="policy file to write")
    _bc_args(b)
    _common(b)
    b.set_defaults(func=_train_bc)
    return ts


def _register_dagger(ts) -> None:
    from .dagger import RELABELS, DaggerConfig

    d = ts.add_parser("dagger", help="DAgger with the planner as expert (or --dart)",
                      description="BC on the demos, then rounds of rollouts whose visited states the "
                                  "planner expert labels, each round refitting on the aggregate.")
    d.add_argument("env_id", help="the demos' env id, e.g. TrackLeg/TrackedEllipse-v0")
    d.add_argument("--demos", required=True, help="a demos directory (trackleg demos --out)")
    d.add_argument("--out", required=True, help="policy file to write (.pt)")
    d.add_argument("--init", default=None, help="start from this policy instead of BC on the demos")
    d.add_argument("--iterations", type=int, default=_default(DaggerConfig, "iterations"),
                   help="DAgger rounds (default %(default)s)")
    d.add_argument("--rollouts", type=int, default=_default(DaggerConfig, "rollouts"),
                   help="episodes per iteration (default %(default)s)")
    d.add_argument("--relabel-every", type=int, default=_default(DaggerConfig, "relabel_every"),
                   help="label every k-th visited state (default %(default)s)")
    d.add_argument("--relabel", default=_default(DaggerConfig, "relabel"), choices=RELABELS,
                   help="expert label: a short re-plan back onto the reference (track), to the goal, "
                        "or the plan plus TVLQR feedback (tvlqr)")
    d.add_argument("--track-nodes", type=int, default=None,
                   help="nodes of a tracking re-plan label (default: per env)")
    d.add_argument("--tvlqr-weights", default=None, metavar="POS,ANGLE,VEL,EFFORT",
                   help="TVLQR weights of the tvlqr label (training.baselines.TVLQRWeights; default "
                        "0.1,0.2,0.5,1.0; a larger effort gives softer gains)")
    d.add_argument("--final-steps", type=int, default=_default(DaggerConfig, "final_steps"),
                   help="gradient steps of a last fit of a new network on the whole aggregate "
                        "(default %(default)s; 0 = the last round's policy)")
    d.add_argument("--fresh-rounds", action="store_true",
                   help="fit a new network (and normalization) to the aggregate every round")
    d.add_argument("--save-samples", default=None, help="write the relabelled samples to this .npz")
    d.add_argument("--beta0", type=float, default=_default(DaggerConfig, "beta0"),
                   help="the expert acts with probability beta0^(i-1) in round i (default %(default)s)")
    d.add_argument("--learner-first", action="store_true",
                   help="beta0^i in round i: the learner acts from round 1")
    d.add_argument("--onpolicy-weight", type=float, default=_default(DaggerConfig, "onpolicy_weight"),
                   help="least share of the relabelled samples in the training set (default %(default)s)")
    d.add_argument("--noise", type=float, default=_default(DaggerConfig, "noise"),
                   help="std of action noise (normalized units)")
    d.add_argument("--dart", action="store_true", help="roll out the expert with noise (DART)")
    d.add_argument("--retrain-steps", type=int, default=_default(DaggerConfig, "retrain_steps"),
                   help="gradient steps per round (default: --steps)")
    d.add_argument("--workers", type=int, default=_default(DaggerConfig, "workers"),
                   help="processes for rollouts and labels (default %(default)s)")
    _bc_args(d)
    _planner_args(d)
    _common(d)
    d.set_defaults(func=_train_dagger)


def _register_rl(ts) -> None:
    for algo in ("ppo", "sac"):
        r = ts.add_parser(algo, help=f"stable-baselines3 {algo.upper()} on the batched env",
                          description=f"stable-baselines3 {algo.upper()} on the batched env. Without --demos "
                                      "it trains from scratch on the plain env (the task's own goals and "
                                      "reward); with --demos it tracks the demos' references. Writes the "
                                      "policy file --out and the SB3 model beside it (<out stem>.zip).")
        r.add_argument("env_id", help="a TrackLeg env id, e.g. TrackLeg/TrackedEllipse-v0")
        r.add_argument("--demos", default=None,
                       help="a demos directory: train on the tracking env over its references "
                            "(default: the plain env, no demos)")
        r.add_argument("--out", required=True, help="policy file to write (.pt); the SB3 zip goes beside it")
        r.add_argument("--bc", default=None, help="a BC/DAgger policy to start from (init bc/residual)")
        # its own dest: `init` is a policy file elsewhere (train dagger), a word here
        r.add_argument("--init", dest="rl_init", default=None, choices=("bc", "residual", "none"),
                       help="start: the BC policy (bc), a residual on it, or SB3's default (none); "
                            "default bc with --bc, else none")
        r.add_argument("--residual-scale", type=float, default=0.2,
                       help="scale of the residual action (init residual; default %(default)s)")
        r.add_argument("--timesteps", type=int, default=50000,
                       help="environment steps over all envs (default %(default)s)")
        r.add_argument("--num-envs", type=int, default=16, help="batched envs (default %(default)s)")
        r.add_argument("--lr", type=float, default=3e-4, help="learning rate (default %(default)s)")
        if algo == "ppo":
            r.add_argument("--anchor", type=float, default=0.0,
                           help="weight of the behaviour-cloning anchor to the starting policy (a KL trust "
                                "region for fine-tuning; training.anchor); default %(default)s = off")
            r.add_argument("--target-kl", type=float, default=None,
                           help="SB3 PPO target_kl: stop an update's epochs early past it (default off)")
        r.add_argument("--tensorboard", default=None, metavar="DIR",
                       help="TensorBoard log directory (episode return, length, success, losses)")
        r.add_argument("--resume", default=None, metavar="ZIP",
                       help="continue training from an SB3 zip written by an earlier run")
        r.add_argument("--log-every", type=int, default=2048, metavar="STEPS",
                       help="print mean episode return, length and success every STEPS steps "
                            "(default %(default)s; 0: only at the end)")
        _common(r)
        r.set_defaults(func=_train_rl, algo=algo)


def _register_evaluate(subparsers) -> None:
    from .evaluate import HELD_OUT_SEED

    e = subparsers.add_parser("evaluate", help="evaluate a policy or a baseline on held-out episodes",
                              description="Track planned references from held-out seeds with a policy "
                                          "file or a baseline and report success rate, tracking error "
                                          "and effort.")
    e.add_argument("env_id", help="a TrackLeg env id, e.g. TrackLeg/TrackedEllipse-v0")
    e.add_argument("controller", help="a policy file, 'expert' (the planner re-planning at every step), "
                                      "'open-loop' or 'tvlqr'")
    e.add_argument("--episodes", type=int, default=100, help="held-out episodes (default %(default)s)")
    e.add_argument("--json", default=None, help="write the report here")
    e.add_argument("--plot", default=None, help="PNG of trajectories against their references")
    e.add_argument("--gif", default=None, help="GIF of the first episode")
    e.add_argument("--workers", type=int, default=1, help="processes (seeds split in blocks)")
    e.add_argument("--reference-hold", type=float, default=None,
                   help="s the episode goes on after the reference (default: the policy's, else 1)")
    e.add_argument("--noise", type=float, default=0.0,
                   help="std of Gaussian noise on every executed action, normalized units (default %(default)s)")
    e.add_argument("--noise-during", default="episode", choices=("episode", "motion"),
                   help="add the noise to every action (episode) or only while the reference runs, not in "
                        "the hold after its end (motion: the at-rest part of success judged without "
                        "noise; default %(default)s)")
    e.add_argument("--mpc-kind", default="goal", choices=("goal", "track"),
                   help="expert: re-plan to the goal over the rest of the horizon, or a window of the "
                        "reference (default %(default)s)")
    e.add_argument("--mpc-nodes", type=int, default=None, help="expert: nodes of a re-plan (default 31)")
    e.add_argument("--mpc-max-iter", type=int, default=30,
                   help="expert: IPOPT iteration limit of a re-plan (default %(default)s)")
    _planner_args(e)
    _common(e, HELD_OUT_SEED)
    e.set_defaults(func=_evaluate)


def _register_pipeline(subparsers) -> None:
    pl = subparsers.add_parser(
        "pipeline", help="plan, demos, BC, DAgger, evaluate, learning curves and GIF on one env",
        description="The whole learning pipeline on one env with its defaults (training.pipeline.PIPELINES): "
                    "one plan, planner demos, behaviour cloning, DAgger rounds with the expert's labels, "
                    "a held-out evaluation (seeds from 100000) of the policy beside open-loop and TVLQR on "
                    "the same plans, learning_curves.png, a GIF and summary.json in --out. Options left "
                    "unset take the env's default.")
    pl.add_argument("env_id", nargs="?", default="TrackLeg/TrackedEllipse-v0", help="TrackLeg env id")
    pl.add_argument("--out", required=True, help="output directory")
    pl.add_argument("--seed", type=int, default=0,
                    help="training seed 0-3 (demo/rollout seed ranges, network init); default %(default)s")
    pl.add_argument("--episodes", "--demos", dest="episodes", type=int, default=None, help="demo episodes")
    pl.add_argument("--workers", type=int, default=2, help="processes (default %(default)s)")
    pl.add_argument("--bc-steps", type=int, default=None, help="gradient steps of BC and of each round")
    pl.add_argument("--hidden", default=None, help="hidden widths, e.g. 128,128")
    pl.add_argument("--dagger-iterations", type=int, default=None, help="DAgger rounds")
    pl.add_argument("--dagger-rollouts", type=int, default=None, help="rollouts per DAgger round")
    pl.add_argument("--relabel", default=None, choices=("tvlqr", "track", "goal"), help="the expert's label")
    pl.add_argument("--noise", type=float, default=None, help="action-noise std of the rollouts")
    pl.add_argument("--fresh-rounds", action=argparse.BooleanOptionalAction, default=None,
                    help="fit a new network (and normalization) every DAgger round (labels wider than "
                         "the demos' actions), or not (--no-fresh-rounds)")
    pl.add_argument("--final-steps", type=int, default=None, help="steps of the final fit on the aggregate")
    pl.add_argument("--select-best", action=argparse.BooleanOptionalAction, default=None,
                    help="evaluate (and save as policy.pt) the round's policy with the best validation "
                         "(default), or the final fit (--no-select-best)")
    pl.add_argument("--eval-episodes", type=int, default=None, help="held-out evaluation episodes")
    pl.add_argument("--val-episodes", type=int, default=None,
                    help="validation episodes after each round (learning curves)")
    pl.add_argument("--baselines", default=None, metavar="LIST",
                    help="controllers evaluated beside the policy on the same plans, comma-separated "
                         "(open-loop, tvlqr, expert) or 'none'; default: open-loop,tvlqr. They do not "
                         "depend on the training seed: one seed's run is enough")
    pl.add_argument("--no-progress", action="store_true", help="no progress bars")
    pl.set_defaults(func=_pipeline)
