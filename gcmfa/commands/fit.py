"""``gcmfa fit``, ``gcmfa embed`` and ``gcmfa reconstruct``.

``gcmfa fit DATA --out MODEL [--max-components K] [--max-latent-dim DMAX]
[--components S --latent-dim d] [--method M] [--init I] [--seed N] [--restarts R]
[--merge-tries M] [--json]`` learns a model (with model selection unless S and d are both given)
and writes it with :func:`gcmfa.inference.io.save_model`. The methods (``--method``) and
initialisations (``--init``) are those the library registers
(:data:`gcmfa.inference.fit.FIT_METHODS`, :data:`gcmfa.inference.initialise.METHODS`). DATA is
``.npy``, ``.npz`` (array ``X`` or ``pose``; the ``pose_layout`` of a ``gcmfa data export`` file
is carried into the model header) or ``.csv``, shape (N, D).

``gcmfa embed MODEL DATA --out G.npy`` writes $E[g \\mid x]$ (f_x->g, Eq. 6);
``gcmfa reconstruct MODEL G.npy --out X.npy`` writes f_g->x(g) (Eq. 7).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.atomic import atomic_file, check_output_file
from gcmfa.commands.inputs import check_seed, load_data, validate_structure_args
from gcmfa.errors import InputError
from gcmfa.inference.fit import FIT_METHODS, NOISE_CHOICES, FitOptions
from gcmfa.inference.initialise import METHODS as INIT_METHODS
from gcmfa.inference.io import load_model, save_model
from gcmfa.inference.mappings import data_to_latent, latent_to_data

# ----------------------------------------------------------------------------- commands


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("fit", help="learn a VBGCMFA (model selection of S and d)")
    p.add_argument("data", metavar="DATA", help=".npy / .npz (X or pose) / .csv of shape (N, D)")
    p.add_argument("--out", required=True, metavar="MODEL", help="model file to write (.npz)")
    p.add_argument("--force", action="store_true", help="replace MODEL if it exists")
    p.add_argument(
        "--max-components",
        type=int,
        default=20,
        metavar="K",
        help="capacity of components for model selection (default 20)",
    )
    p.add_argument(
        "--max-latent-dim",
        type=int,
        default=5,
        metavar="DMAX",
        help="latent dimensions before ARD pruning (default 5)",
    )
    p.add_argument(
        "--components",
        type=int,
        default=None,
        metavar="S",
        help="fix S (with --latent-dim: no model selection)",
    )
    p.add_argument("--latent-dim", type=int, default=None, metavar="d", help="fix d (with S)")
    p.add_argument(
        "--method",
        default="vbgcmfa",
        choices=list(FIT_METHODS),
        help="; ".join(f"{m.name}: {m.description}" for m in FIT_METHODS.values()),
    )
    p.add_argument("--init", default="isomap", choices=INIT_METHODS,
                   help="latent initialisation (default isomap: docs/decisions.md)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--restarts", type=int, default=1, help="repeat with seeds seed.. and keep the highest F"
    )
    p.add_argument(
        "--merge-tries",
        type=int,
        default=None,
        metavar="M",
        help="merge proposals per ranking (fold score, pooled Gaussian) when the split search "
        "stops (default: 3 for vbgcmfa, 0 for post-coordination, Beal's search; 0 turns them off)",
    )
    p.add_argument("--max-iter", type=int, default=500, help="CAVI sweeps per re-convergence")
    p.add_argument("--tol", type=float, default=1e-6, help="relative change of F to stop")
    p.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    p.add_argument(
        "--noise",
        default="auto",
        choices=list(NOISE_CHOICES),
        help="diagonal: one diagonal Psi shared by the components (the paper); isotropic: "
        "Psi = sigma^2 I; component: one diagonal Psi_s per component (vbgcmfa, svi); auto "
        "(default): diagonal, and if that fit calls most of a coordinate's variance noise, "
        "isotropic too, keeping the higher F (--json: noise_choice; docs/decisions.md)",
    )
    p.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    p.set_defaults(func=run_fit)

    e = subparsers.add_parser("embed", help="f_x->g: latent coordinates of data (Eq. 6)")
    e.add_argument("model", metavar="MODEL")
    e.add_argument("data", metavar="DATA")
    e.add_argument("--out", required=True, metavar="G.npy")
    e.add_argument("--force", action="store_true", help="replace G.npy if it exists")
    e.add_argument("--seed", type=int, default=0, help="unused (deterministic)")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=run_embed)

    r = subparsers.add_parser("reconstruct", help="f_g->x: data from latent coordinates (Eq. 7)")
    r.add_argument("model", metavar="MODEL")
    r.add_argument("latent", metavar="G.npy")
    r.add_argument("--out", required=True, metavar="X.npy")
    r.add_argument("--force", action="store_true", help="replace X.npy if it exists")
    r.add_argument("--seed", type=int, default=0, help="unused (deterministic)")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=run_reconstruct)


def _validate_structure(args) -> None:
    validate_structure_args(
        args,
        ("max_components", "max_latent_dim", "components", "latent_dim", "max_iter", "restarts"),
    )


def _progress(rec) -> None:
    before = "" if rec.elbo_before is None else f"{rec.elbo_before:.6g} -> "
    print(
        f"[{rec.proposal}] parent={rec.parent} F {before}{rec.elbo_after:.6g} "
        f"accepted={rec.accepted} S={rec.num_components} d={rec.latent_dim} "
        f"({rec.iterations} sweeps, {rec.seconds:.2f} s) {rec.note}".rstrip(),
        file=sys.stderr,
        flush=True,
    )


def fit_options(args, method) -> FitOptions:
    """The :class:`~gcmfa.inference.fit.FitOptions` of the parsed flags, checked against what the
    registered ``method`` supports (one error line for a flag it cannot honour)."""
    _validate_structure(args)
    if args.merge_tries is not None and args.merge_tries < 0:
        raise InputError(f"--merge-tries: must be a non-negative integer, got {args.merge_tries}")
    fixed = args.components is not None
    if method.search is None and not fixed:
        raise InputError(
            f"--method {method.name}: it does no model selection; give --components and "
            "--latent-dim"
        )
    if method.search is None and args.merge_tries is not None:
        raise InputError(f"--merge-tries: --method {method.name} does no model search")
    if args.noise not in method.noises:
        raise InputError(
            f"--noise {args.noise}: --method {method.name} takes {', '.join(method.noises)}"
        )
    if not method.restarts and args.restarts != 1:
        raise InputError(f"--method {method.name}: --restarts is not supported (one run per fit)")
    search = None
    if args.merge_tries is not None:  # otherwise the method's own search
        m = args.merge_tries  # both rankings: the fold score's and the pooled Gaussian's
        search = dataclasses.replace(method.search, merge_tries=m, likelihood_merges=m)
    return FitOptions(
        max_components=args.max_components,
        max_latent_dim=args.max_latent_dim,
        components=args.components,
        latent_dim=args.latent_dim,
        init=args.init,
        seed=args.seed,
        restarts=args.restarts,
        max_iter=args.max_iter,
        tol=args.tol,
        dtype=jnp.float64 if args.dtype == "float64" else jnp.float32,
        noise=args.noise,
        search=search,
    )


def run_fit(args) -> int:
    method = FIT_METHODS[args.method]
    options = fit_options(args, method)
    check_output_file(args.out, force=args.force)
    x, layout = load_data(args.data)
    if args.init in ("lle", "isomap") and x.shape[0] <= options.n_neighbors + 1:
        raise InputError(f"{args.data}: too few rows for {args.init} ({x.shape[0]})")
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    t0 = time.perf_counter()
    out = method.fit(x, options, progress=_progress)
    seconds = time.perf_counter() - t0
    fitted = out.fitted
    if layout is not None:
        fitted.meta["pose_layout"] = layout
    fitted.meta["data"] = {
        "source": str(args.data),
        "num_data": int(x.shape[0]),
        "obs_dim": int(x.shape[1]),
    }
    if not all(np.all(np.isfinite(np.asarray(a))) for a in fitted.params):
        raise InputError(
            f"{args.data}: the fit diverged (non-finite parameters); rescale the data or try "
            "--dtype float64"
        )
    save_model(args.out, fitted)
    summary = dict(out.summary)
    summary.update(seconds=seconds, out=str(args.out), method=args.method)
    noisy = summary.get("noise_warning") or []
    if noisy:
        shares = ", ".join(f"{i}: {summary['noise_share'][i]:.0%}" for i in noisy)
        hint = " (try --noise auto)" if args.noise == "diagonal" else ""
        print(f"gcmfa fit: warning: the model calls most of these coordinates' variance noise "
              f"({shares}); it does not explain them{hint}", file=sys.stderr)  # fmt: skip
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"{args.out}: {args.method}, S={summary['num_components']}, "
            f"d={summary['latent_dim']}, F={summary['elbo']:.6g}, noise {summary['noise']}, "
            f"{summary['iterations']} sweeps, {seconds:.1f} s"
        )
    return 0


def _params_jnp(params):
    return type(params)(*(jnp.asarray(a) for a in params))


def _finite_output(a: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(a)):
        raise InputError(f"{what}: the result is not finite (values too large for the model's dtype)")
    return a


def run_embed(args) -> int:
    check_seed(args.seed)
    check_output_file(args.out, force=args.force)
    fitted = load_model(args.model)
    x, _ = load_data(args.data, min_rows=1)
    if x.shape[1] != fitted.params.obs_dim:
        raise InputError(
            f"{args.data}: has {x.shape[1]} columns, the model expects {fitted.params.obs_dim}"
        )
    if np.asarray(fitted.params.means).dtype == np.float64:
        jax.config.update("jax_enable_x64", True)
    g = _finite_output(np.asarray(data_to_latent(_params_jnp(fitted.params), x).mean), args.data)
    with atomic_file(args.out) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, g)
    summary = {"out": str(args.out), "num_data": int(g.shape[0]), "latent_dim": int(g.shape[1])}
    print(json.dumps(summary) if args.json else f"{args.out}: {g.shape[0]} x {g.shape[1]}")
    return 0


def run_reconstruct(args) -> int:
    check_seed(args.seed)
    check_output_file(args.out, force=args.force)
    fitted = load_model(args.model)
    g, _ = load_data(args.latent, min_rows=1)
    if g.shape[1] != fitted.params.latent_dim:
        raise InputError(
            f"{args.latent}: has {g.shape[1]} columns, the model's latent "
            f"dimension is {fitted.params.latent_dim}"
        )
    if np.asarray(fitted.params.means).dtype == np.float64:
        jax.config.update("jax_enable_x64", True)
    x = _finite_output(np.asarray(latent_to_data(_params_jnp(fitted.params), g)), args.latent)
    with atomic_file(args.out) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, x)
    summary = {"out": str(args.out), "num_data": int(x.shape[0]), "obs_dim": int(x.shape[1])}
    print(json.dumps(summary) if args.json else f"{args.out}: {x.shape[0]} x {x.shape[1]}")
    return 0
