"""``gcmfa fit``, ``gcmfa embed`` and ``gcmfa reconstruct``.

``gcmfa fit DATA --out MODEL [--max-components K] [--max-latent-dim DMAX]
[--components S --latent-dim d] [--method vbgcmfa|post-coordination] [--init lle|pca] [--seed N] [--restarts R] [--merge-tries M]
[--json]`` learns a model (with model selection unless S and d are both given) and writes it with
:func:`gcmfa.inference.io.save_model`. DATA is ``.npy``, ``.npz`` (array ``X`` or ``pose``; the
``pose_layout`` of a ``gcmfa data export`` file is carried into the model header) or ``.csv``,
shape (N, D).

``gcmfa embed MODEL DATA --out G.npy`` writes $E[g \\mid x]$ (f_x->g, Eq. 6);
``gcmfa reconstruct MODEL G.npy --out X.npy`` writes f_g->x(g) (Eq. 7).

Fit methods are looked up in :data:`FIT_METHODS` (name -> function ``(x, options) -> FitOutput``);
:func:`register_method` adds one (e.g. ``svi``).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from gcmfa.atomic import atomic_file
from gcmfa.errors import InputError

MIN_ROWS = 20


# ----------------------------------------------------------------------------- methods


def _fit_vbgcmfa(x, options: dict):
    from gcmfa.inference.selection import fit_vbgcmfa

    return fit_vbgcmfa(x, **options)


def _fit_post_coordination(x, options: dict):
    from gcmfa.inference.alignment import fit_post_coordination

    return fit_post_coordination(x, **options)


FIT_METHODS = {
    "vbgcmfa": _fit_vbgcmfa,
    "post-coordination": _fit_post_coordination,
}


def register_method(name: str, fn) -> None:
    """Register a fit method ``fn(x (N, D) ndarray, options: dict) -> FitOutput``.

    ``options`` holds ``max_components, max_latent_dim, components, latent_dim, init, seed,
    restarts, max_iter, tol, dtype, noise, progress`` and, when ``--merge-tries`` is given,
    ``merge_tries``; ``FitOutput`` (:class:`gcmfa.inference.selection.FitOutput`)
    carries the :class:`gcmfa.inference.io.FittedModel` and the ``--json`` summary.
    """
    FIT_METHODS[name] = fn


def _load_optional_methods() -> None:
    """Let other modules register methods (e.g. ``gcmfa.inference.svi.register_fit_method``)."""
    try:
        from gcmfa.inference import svi
    except Exception:  # noqa: BLE001 - an optional method must never break `gcmfa fit`
        return
    hook = getattr(svi, "register_fit_method", None)
    if callable(hook):
        hook(register_method)


# ----------------------------------------------------------------------------- input


def _check_matrix(x, source: str, min_rows: int = MIN_ROWS) -> np.ndarray:
    try:
        x = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{source}: not a numeric array") from None
    if x.ndim != 2:
        raise InputError(f"{source}: expected a 2-D array (N, D), got shape {x.shape}")
    if x.shape[1] < 1:
        raise InputError(f"{source}: no columns")
    if x.shape[0] < min_rows:
        raise InputError(f"{source}: too few rows ({x.shape[0]}; need at least {min_rows})")
    if not np.all(np.isfinite(x)):
        bad = int(np.sum(~np.isfinite(x)))
        raise InputError(f"{source}: contains {bad} NaN or infinite values")
    return x


def load_data(path: str, min_rows: int = MIN_ROWS) -> tuple[np.ndarray, list | None]:
    """Read DATA (.npy, .npz with ``X`` or ``pose``, or .csv) as (N, D) float64, plus the
    ``pose_layout`` of a ``gcmfa data export`` file (or ``None``)."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{path}: no such file")
    suffix = p.suffix.lower()
    layout = None
    try:
        if suffix == ".npy":
            x = np.load(p, allow_pickle=False)
        elif suffix == ".npz":
            with np.load(p, allow_pickle=False) as npz:
                key = "X" if "X" in npz.files else "pose" if "pose" in npz.files else None
                if key is None:
                    raise InputError(
                        f"{path}: .npz has no array 'X' or 'pose' "
                        f"(found {', '.join(npz.files) or 'nothing'})"
                    )
                x = npz[key]
                if "pose_layout" in npz.files:
                    layout = json.loads(str(npz["pose_layout"]))
        elif suffix == ".csv":
            try:
                x = np.loadtxt(p, delimiter=",", ndmin=2)
            except ValueError:
                x = np.loadtxt(p, delimiter=",", ndmin=2, skiprows=1)  # one header line
        else:
            raise InputError(f"{path}: unknown data format (use .npy, .npz or .csv)")
    except InputError:
        raise
    except (OSError, ValueError, EOFError) as err:
        raise InputError(
            f"{path}: cannot read ({str(err).splitlines()[0] if str(err) else err})"
        ) from None
    except Exception as err:  # zipfile.BadZipFile and friends from truncated files
        raise InputError(f"{path}: cannot read ({type(err).__name__})") from None
    return _check_matrix(x, path, min_rows), layout


def _load_model(path: str):
    from gcmfa.inference.io import load_model

    return load_model(path)


# ----------------------------------------------------------------------------- commands


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("fit", help="learn a VBGCMFA (model selection of S and d)")
    p.add_argument("data", metavar="DATA", help=".npy / .npz (X or pose) / .csv of shape (N, D)")
    p.add_argument("--out", required=True, metavar="MODEL", help="model file to write (.npz)")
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
        help="vbgcmfa (default), post-coordination, or a registered method",
    )
    p.add_argument("--init", default="lle", choices=["lle", "pca"], help="latent initialisation")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--restarts", type=int, default=1, help="repeat with seeds seed.. and keep the highest F"
    )
    p.add_argument(
        "--merge-tries",
        type=int,
        default=None,
        metavar="M",
        help="merge proposals when the split search stops (default: 3 for vbgcmfa, 0 for "
        "post-coordination, Beal's search; 0 turns them off)",
    )
    p.add_argument("--max-iter", type=int, default=500, help="CAVI sweeps per re-convergence")
    p.add_argument("--tol", type=float, default=1e-6, help="relative change of F to stop")
    p.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    p.add_argument(
        "--noise",
        default="diagonal",
        choices=["diagonal", "isotropic"],
        help="shared diagonal Psi (the paper) or Psi = sigma^2 I",
    )
    p.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    p.set_defaults(func=run_fit)

    e = subparsers.add_parser("embed", help="f_x->g: latent coordinates of data (Eq. 6)")
    e.add_argument("model", metavar="MODEL")
    e.add_argument("data", metavar="DATA")
    e.add_argument("--out", required=True, metavar="G.npy")
    e.add_argument("--seed", type=int, default=0, help="unused (deterministic)")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=run_embed)

    r = subparsers.add_parser("reconstruct", help="f_g->x: data from latent coordinates (Eq. 7)")
    r.add_argument("model", metavar="MODEL")
    r.add_argument("latent", metavar="G.npy")
    r.add_argument("--out", required=True, metavar="X.npy")
    r.add_argument("--seed", type=int, default=0, help="unused (deterministic)")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=run_reconstruct)


def validate_structure_args(args, positive_ints: tuple[str, ...]) -> None:
    """Check --components/--latent-dim (both or neither), positive integers and a positive --tol.

    Shared by ``gcmfa fit`` and ``gcmfa compare``.
    """
    if (args.components is None) != (args.latent_dim is None):
        raise InputError("--components and --latent-dim: give both (fixed structure) or neither")
    for name in positive_ints:
        value = getattr(args, name)
        if value is not None and value < 1:
            raise InputError(f"--{name.replace('_', '-')}: must be a positive integer, got {value}")
    if not args.tol > 0:
        raise InputError(f"--tol: must be positive, got {args.tol}")


def _validate_structure(args) -> None:
    validate_structure_args(
        args,
        ("max_components", "max_latent_dim", "components", "latent_dim", "max_iter", "restarts"),
    )


def run_fit(args) -> int:
    _validate_structure(args)
    if args.merge_tries is not None and args.merge_tries < 0:
        raise InputError(f"--merge-tries: must be a non-negative integer, got {args.merge_tries}")
    _load_optional_methods()
    if args.method not in FIT_METHODS:
        raise InputError(
            f"--method: unknown method {args.method!r} (choose from {', '.join(FIT_METHODS)})"
        )
    x, layout = load_data(args.data)
    d_cap = args.latent_dim if args.latent_dim is not None else args.max_latent_dim
    if args.init == "lle" and x.shape[0] <= 12 + 1:
        raise InputError(f"{args.data}: too few rows for LLE ({x.shape[0]})")
    if args.dtype == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    def progress(rec):
        before = "" if rec.elbo_before is None else f"{rec.elbo_before:.6g} -> "
        print(
            f"[{rec.proposal}] parent={rec.parent} F {before}{rec.elbo_after:.6g} "
            f"accepted={rec.accepted} S={rec.num_components} d={rec.latent_dim} "
            f"({rec.iterations} sweeps, {rec.seconds:.2f} s) {rec.note}".rstrip(),
            file=sys.stderr,
            flush=True,
        )

    options = dict(
        max_components=args.max_components,
        max_latent_dim=d_cap,
        components=args.components,
        latent_dim=args.latent_dim,
        init=args.init,
        seed=args.seed,
        restarts=args.restarts,
        max_iter=args.max_iter,
        tol=args.tol,
        dtype=jnp.float64 if args.dtype == "float64" else jnp.float32,
        noise=args.noise,
        progress=progress,
    )
    if args.merge_tries is not None:  # otherwise each method's own default
        options["merge_tries"] = args.merge_tries
    t0 = time.perf_counter()
    out = FIT_METHODS[args.method](x, options)
    seconds = time.perf_counter() - t0
    fitted = out.fitted
    if layout is not None:
        fitted.meta["pose_layout"] = layout
    fitted.meta.setdefault("method", args.method)
    fitted.meta["data"] = {
        "source": str(args.data),
        "num_data": int(x.shape[0]),
        "obs_dim": int(x.shape[1]),
    }
    params = fitted.params
    if not all(np.all(np.isfinite(np.asarray(a))) for a in params):
        raise RuntimeError("the fit produced non-finite parameters")
    from gcmfa.inference.io import save_model

    save_model(args.out, fitted)
    summary = dict(out.summary)
    summary.update(seconds=seconds, out=str(args.out), method=args.method)
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"{args.out}: {args.method}, S={summary['num_components']}, "
            f"d={summary['latent_dim']}, F={summary['elbo']:.6g}, "
            f"{summary['iterations']} sweeps, {seconds:.1f} s"
        )
    return 0


def _params_jnp(params):
    import jax.numpy as jnp

    return type(params)(*(jnp.asarray(a) for a in params))


def run_embed(args) -> int:
    fitted = _load_model(args.model)
    x, _ = load_data(args.data, min_rows=1)
    if x.shape[1] != fitted.params.obs_dim:
        raise InputError(
            f"{args.data}: has {x.shape[1]} columns, the model expects {fitted.params.obs_dim}"
        )
    if np.asarray(fitted.params.means).dtype == np.float64:
        import jax

        jax.config.update("jax_enable_x64", True)
    from gcmfa.inference.mappings import data_to_latent

    g = np.asarray(data_to_latent(_params_jnp(fitted.params), x).mean)
    with atomic_file(args.out) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, g)
    summary = {"out": str(args.out), "num_data": int(g.shape[0]), "latent_dim": int(g.shape[1])}
    print(json.dumps(summary) if args.json else f"{args.out}: {g.shape[0]} x {g.shape[1]}")
    return 0


def run_reconstruct(args) -> int:
    fitted = _load_model(args.model)
    g, _ = load_data(args.latent, min_rows=1)
    if g.shape[1] != fitted.params.latent_dim:
        raise InputError(
            f"{args.latent}: has {g.shape[1]} columns, the model's latent "
            f"dimension is {fitted.params.latent_dim}"
        )
    if np.asarray(fitted.params.means).dtype == np.float64:
        import jax

        jax.config.update("jax_enable_x64", True)
    from gcmfa.inference.mappings import latent_to_data

    x = np.asarray(latent_to_data(_params_jnp(fitted.params), g))
    with atomic_file(args.out) as tmp:
        with open(tmp, "wb") as fh:
            np.save(fh, x)
    summary = {"out": str(args.out), "num_data": int(x.shape[0]), "obs_dim": int(x.shape[1])}
    print(json.dumps(summary) if args.json else f"{args.out}: {x.shape[0]} x {x.shape[1]}")
    return 0
