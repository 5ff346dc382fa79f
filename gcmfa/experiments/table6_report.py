"""Table 6's targets and reports: ours against each baseline, the Table 6 / Table 5 markdown, Fig. 4
(error against frame) and the overlays like Figs. 5-9.

The methods are the trackers of :mod:`gcmfa.tracking.filters.registry`; the targets compare the
one whose role is ``"ours"`` (the MHT) with each ``"baseline"``: its error at most
:data:`TARGET_RATIO` times the :data:`TARGET_BASELINE`'s (the APF's; the paper's Table 6 has
roughly 0.6) and faster than it, and below every other baseline's. Their JSON keys are
``<ours>_le_0.6_apf``, ``<ours>_lt_<baseline>``, ``<ours>_faster_than_apf``,
``ratio_<ours>_<baseline>`` and ``speedup_vs_apf`` (for the MHT: ``mht_le_0.6_apf``,
``mht_lt_gplvm``, ``mht_faster_than_apf``, ``ratio_mht_apf``, ``ratio_mht_gplvm``,
``speedup_vs_apf``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from gcmfa.atomic import atomic_file
from gcmfa.tracking.filters import registry
from gcmfa.tracking.mocap.kinematics import forward_kinematics
from gcmfa.tracking.observe.overlay import save_sequence_overlay
from gcmfa.tracking.track import sequence_skeleton

TARGET_RATIO = 0.6  # the target: MHT error <= 0.6 x the APF's (the paper: roughly 0.6)
TARGET_BASELINE = "apf"  # the baseline of that target and of the speed comparison


def ours() -> str:
    """The name of the tracker whose role is ``"ours"``."""
    return registry.names("ours")[0]


def method_order(methods) -> list[str]:
    """The names among ``methods`` in registry order (ours first); unregistered ones last."""
    known = [n for n in registry.names() if n in methods]
    return known + sorted(m for m in methods if m not in registry.TRACKERS)


def baselines(methods) -> list[str]:
    """The names among ``methods`` other than ours, in :func:`method_order`."""
    return [n for n in method_order(methods) if n != ours()]


def label(name: str) -> str:
    """A method's name in tables and figures (ours marked)."""
    spec = registry.TRACKERS.get(name)
    text = spec.label if spec else name
    return f"{text} (ours)" if name == ours() else text


def short_label(name: str) -> str:
    spec = registry.TRACKERS.get(name)
    return spec.label if spec else name


def targets(methods: dict) -> dict:
    """The targets of one action from its per-method entries (``mean_mm``,
    ``seconds_per_frame``), ours against each baseline (module docstring)."""
    o, m = ours(), methods
    err = {k: m[k]["mean_mm"] for k in m}
    spf = {k: m[k]["seconds_per_frame"] for k in m}
    bases = baselines(m)
    out = {}
    for b in bases:
        if b == TARGET_BASELINE:
            out[f"{o}_le_{TARGET_RATIO}_{b}"] = err[o] <= TARGET_RATIO * err[b]
        else:
            out[f"{o}_lt_{b}"] = err[o] < err[b]
    if TARGET_BASELINE in bases:
        out[f"{o}_faster_than_{TARGET_BASELINE}"] = spf[o] < spf[TARGET_BASELINE]
    for b in bases:
        out[f"ratio_{o}_{b}"] = err[o] / err[b]
    if TARGET_BASELINE in bases:
        out[f"speedup_vs_{TARGET_BASELINE}"] = spf[TARGET_BASELINE] / spf[o]
    return out


def save_overlay(path, seq, res, gt) -> None:
    """Overlay a tracked sequence's estimates (first, middle, last frame) on its silhouettes."""
    skel = sequence_skeleton(gt)
    t = res.pose.shape[0]
    frames = sorted({0, t // 2, t - 1})
    fk = jax.vmap(forward_kinematics, in_axes=(0, 0, 0, None))
    joints = np.asarray(
        fk(
            jnp.asarray(res.pose[frames], jnp.float32),
            jnp.asarray(res.heading[frames], jnp.float32),
            jnp.asarray(res.pelvis[frames], jnp.float32),
            skel,
        )
    )
    save_sequence_overlay(path, seq, frames, estimate=joints)


def plot_fig4(path, result, floors=None):
    """Fig. 4 analogue: each method's error against frame, one panel per action.

    ``floors`` (optional, action -> per-frame mm): the best latent point of each frame
    (:mod:`gcmfa.experiments.latent_floor`), drawn dashed with the target 0.6 x the APF's mean.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    acts = list(result["actions"])
    fig, axes = plt.subplots(1, len(acts), figsize=(4 * len(acts), 3), squeeze=False)
    for ax, a in zip(axes[0], acts, strict=True):
        methods = result["actions"][a]["methods"]
        for method in method_order(methods):
            ax.plot(methods[method]["per_frame_mm"], label=label(method))
        if floors is not None and a in floors:
            ax.plot(floors[a], "k--", lw=1, label="best latent point (floor)")
            base = methods[TARGET_BASELINE]["mean_mm"]
            ax.axhline(
                TARGET_RATIO * base,
                color="grey",
                lw=1,
                ls=":",
                label=f"target {TARGET_RATIO} x {short_label(TARGET_BASELINE)} mean",
            )
        ax.set_title(a)
        ax.set_xlabel("frame")
        ax.set_ylabel("mean 3D error (mm)")
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)


def _cell(m: dict) -> str:
    text = f"{m['mean_mm']:.1f} ({m['sd_mm']:.1f})"
    trials = m.get("trial_mean_mm", [])
    if len(trials) > 1:
        text += f" [{min(trials):.0f}-{max(trials):.0f}]"
    return text


def _table6(result: dict) -> list[str]:
    first = next(iter(result["actions"].values()), {"methods": {}})["methods"]
    o, bases = ours(), baselines(first)
    cols = bases + [o]
    header = (
        ["action (test clip)"]
        + [label(k) for k in cols]
        + [f"s/frame {short_label(k)}" for k in cols]
        + [f"{short_label(o)}/{short_label(b)}" for b in bases]
    )
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for a, e in result["actions"].items():
        m, t = e["methods"], e["targets"]
        cells = [_cell(m[k]) if k in m else "-" for k in cols]
        secs = [f"{m[k]['seconds_per_frame']:.3f}" if k in m else "-" for k in cols]
        ratios = [f"{t[f'ratio_{o}_{b}']:.2f}" if f"ratio_{o}_{b}" in t else "-" for b in bases]
        row = [f"{a} ({e['test_clip']}, {e.get('protocol', '')})"] + cells + secs + ratios
        lines.append("| " + " | ".join(row) + " |")
    return lines


def format_tables(result: dict) -> str:
    """Table 6 and Table 5 analogues as markdown."""
    lines = [
        "Table 6 analogue: mean (sd) 3D error in mm over 15 markers; seconds per frame"
        + (
            f"; mean over {result['settings']['trials']} tracker seeds [min-max of their means]"
            if result["settings"].get("trials", 1) > 1
            else ""
        ),
        "",
        *_table6(result),
    ]
    s = result["settings"]
    lines += [
        "",
        f"settings: {s['frames']} frames, {s.get('noise', 'realistic')} noise, init={s['init']}, "
        f"particles={s['particles']}, seed={s['seed']}, trials={s.get('trials', 1)}, "
        f"quick={s['quick']}"
        + (f", MHT overrides {s['mht']}" if s.get("mht") else "")
        + (
            f", rendered body radii varied (log sd {s['body_variation']})"
            if s.get("body_variation")
            else ""
        ),
        "",
        "Table 5 analogue: components S and latent dimension d chosen per action",
        "",
        "| action | S | d | caps (S / d) | training frames | fit seconds | stand-in note |",
        "|---|---|---|---|---|---|---|",
    ]
    for a, e in result["actions"].items():
        t5 = e["table5"]
        caps = f"{t5.get('max_components', '?')} / {t5.get('max_latent_dim', '?')}"
        lines.append(
            f"| {a} | {t5['num_components']} | {t5['latent_dim']} | {caps} | "
            f"{t5['train_frames']} | {t5['fit_seconds']:.1f} | {e['note']} |"
        )
    return "\n".join(lines)
