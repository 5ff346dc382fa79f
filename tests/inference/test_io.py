"""Model files: exact round trip, refusal of other versions, pickles and truncated files."""

import json
import zipfile

import jax.numpy as jnp
import numpy as np
import pytest

from gcmfa.errors import InputError
from gcmfa.inference.io import FORMAT_VERSION, FittedModel, load_model, save_model
from gcmfa.inference.posterior import (
    Posterior,
    QDirichlet,
    QGamma,
    QGaussian,
    QPoint,
    QRowGaussian,
)
from gcmfa.models.types import GCMFAParams


def _params(rng, s=3, d=2, dd=4, full=False):
    lv = rng.random((s, d)) + 0.1
    if full:
        lv = np.einsum("sk,kl->skl", lv, np.eye(d))
    return GCMFAParams(
        weights=np.full(s, 1.0 / s),
        means=rng.standard_normal((s, dd)),
        loadings=rng.standard_normal((s, dd, d)),
        centres=rng.standard_normal((s, d)),
        latent_variances=lv,
        noise_variances=rng.random(dd) + 0.01,
    )


def _posterior(rng, k=4, d=2, dd=4, noise_point=False):
    g = lambda *shape: rng.random(shape) + 0.5  # noqa: E731
    noise = QPoint(g(dd)) if noise_point else QGamma(g(dd), g(dd))
    return Posterior(
        weights=QDirichlet(g(k)),
        ard_precision=QGamma(g(k, d), g(k, d)),
        loadings=QRowGaussian(g(k, dd, d + 1), g(k, dd, d + 1, d + 1)),
        centres=QGaussian(g(k, d), g(k, d, d)),
        latent_precision=QGamma(g(k, d), g(k, d)),
        noise_precision=noise,
        active=np.array([True, True, False, True]),
        active_dims=np.array([True, True]),
    )


@pytest.mark.parametrize("noise_point", [False, True])
def test_round_trip_is_exact(tmp_path, noise_point):
    rng = np.random.default_rng(0)
    fitted = FittedModel(
        params=_params(rng),
        posterior=_posterior(rng, noise_point=noise_point),
        meta={
            "method": "vbgcmfa",
            "elbo": -12.5,
            "pose_layout": [{"name": "a", "start": 0, "stop": 3}],
        },
        history=[{"step": 0, "proposal": "initial", "elbo_after": -13.0, "accepted": True}],
    )
    path = save_model(tmp_path / "m.npz", fitted)
    back = load_model(path)
    for a, b in zip(fitted.params, back.params, strict=True):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    assert type(back.posterior) is Posterior
    assert type(back.posterior.noise_precision) is (QPoint if noise_point else QGamma)
    for a, b in zip(
        np.asarray(fitted.posterior.loadings.cov),
        np.asarray(back.posterior.loadings.cov),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(back.posterior.active, fitted.posterior.active)
    assert back.history == fitted.history
    assert back.meta["format_version"] == FORMAT_VERSION
    assert back.meta["pose_layout"] == fitted.meta["pose_layout"]
    assert (back.meta["num_components"], back.meta["latent_dim"], back.meta["obs_dim"]) == (3, 2, 4)
    assert back.meta["elbo"] == -12.5


def test_round_trip_float32_and_full_latent_covariances(tmp_path):
    rng = np.random.default_rng(1)
    p = _params(rng, full=True)
    p = GCMFAParams(*(np.asarray(a, np.float32) for a in p))
    back = load_model(save_model(tmp_path / "m.npz", FittedModel(params=p)))
    assert back.posterior is None and back.history == []
    for a, b in zip(p, back.params, strict=True):
        assert b.dtype == np.float32
        np.testing.assert_array_equal(a, b)


def test_jax_arrays_are_saved(tmp_path):
    rng = np.random.default_rng(2)
    p = GCMFAParams(*(jnp.asarray(a) for a in _params(rng)))
    back = load_model(save_model(tmp_path / "m.npz", FittedModel(params=p)))
    np.testing.assert_array_equal(np.asarray(p.means), back.params.means)


def _rewrite_header(path, out, **changes):
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(str(arrays["header"]))
    header.update(changes)
    arrays["header"] = np.array(json.dumps(header))
    np.savez(out, **arrays)


def test_other_format_version_refused(tmp_path):
    path = save_model(tmp_path / "m.npz", FittedModel(params=_params(np.random.default_rng(3))))
    _rewrite_header(path, tmp_path / "v2.npz", format_version=FORMAT_VERSION + 1)
    with pytest.raises(InputError, match="format_version"):
        load_model(tmp_path / "v2.npz")


def test_pickles_truncation_and_garbage_refused(tmp_path):
    # an object array needs pickle: refused
    np.savez(tmp_path / "obj.npz", header=np.array([{"a": 1}], dtype=object))
    with pytest.raises(InputError):
        load_model(tmp_path / "obj.npz")
    path = save_model(tmp_path / "m.npz", FittedModel(params=_params(np.random.default_rng(4))))
    raw = path.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError):
        load_model(tmp_path / "trunc.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file at all")
    with pytest.raises(InputError):
        load_model(tmp_path / "junk.npz")
    np.savez(tmp_path / "nohdr.npz", x=np.zeros(3))
    with pytest.raises(InputError, match="header"):
        load_model(tmp_path / "nohdr.npz")
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "missing.npz")
    assert zipfile.is_zipfile(path)


def test_shape_mismatch_refused(tmp_path):
    path = save_model(tmp_path / "m.npz", FittedModel(params=_params(np.random.default_rng(5))))
    _rewrite_header(path, tmp_path / "bad.npz", latent_dim=7)
    with pytest.raises(InputError, match="shape"):
        load_model(tmp_path / "bad.npz")


def test_failed_write_leaves_nothing(tmp_path):
    fitted = FittedModel(params=_params(np.random.default_rng(6)), meta={"bad": object()})
    with pytest.raises(TypeError):
        save_model(tmp_path / "m.npz", fitted)
    assert list(tmp_path.iterdir()) == []


def _with_posterior(tmp_path, name="m.npz"):
    rng = np.random.default_rng(7)
    fitted = FittedModel(params=_params(rng), posterior=_posterior(rng))
    return save_model(tmp_path / name, fitted)


def _edit(path, out, edit):
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    header = json.loads(str(arrays["header"]))
    edit(header, arrays)
    arrays["header"] = np.array(json.dumps(header))
    np.savez(out, **arrays)
    return out


@pytest.mark.parametrize(
    "node",
    [
        {"type": "mkdir", "fields": {"path": {"array": "posterior.active"}}},
        {"class": ["gcmfa.atomic", "os.mkdir"], "fields": {"path": {"array": "posterior.active"}}},
        {"type": "os.system", "fields": {}},
        {"type": "Posterior", "fields": {"weights": {"type": "print", "fields": {}}}},
    ],
)
def test_a_header_cannot_name_a_callable(tmp_path, monkeypatch, node):
    """The issue's dangerous case: a header naming any callable is refused; nothing is called."""
    path = _with_posterior(tmp_path)
    bad = _edit(path, tmp_path / "evil.npz", lambda h, a: h.update(posterior=node))
    calls = []
    monkeypatch.setattr("os.mkdir", lambda *a, **k: calls.append(a))
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match="posterior"):
        load_model(bad)
    assert calls == []


def test_version_1_files_are_migrated_and_only_to_known_types(tmp_path):
    path = _with_posterior(tmp_path)

    def to_v1(node):
        if isinstance(node, dict) and "type" in node:
            return {
                "class": ["gcmfa.inference.posterior", node["type"]],
                "fields": {k: to_v1(v) for k, v in node["fields"].items()},
            }
        return node

    v1 = _edit(path, tmp_path / "v1.npz",
               lambda h, a: h.update(format_version=1, posterior=to_v1(h["posterior"])))  # fmt: skip
    back = load_model(v1)
    assert type(back.posterior) is Posterior and back.meta["format_version"] == 1
    np.testing.assert_array_equal(back.posterior.loadings.mean, load_model(path).posterior.loadings.mean)

    def elsewhere(h, a):
        h.update(format_version=1, posterior=to_v1(h["posterior"]))
        h["posterior"]["class"] = ["gcmfa.tracking.mocap.skeleton", "Posterior"]

    with pytest.raises(InputError, match="posterior type"):
        load_model(_edit(path, tmp_path / "v1bad.npz", elsewhere))


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda h, a: a.__setitem__("params.means", a["params.means"] * np.nan), "finite"),
        (lambda h, a: a.__setitem__("params.noise_variances", a["params.noise_variances"] * np.inf),
         "finite"),  # fmt: skip
        (lambda h, a: a.__setitem__("params.weights", a["params.weights"] * 0.0), "weights"),
        (lambda h, a: a.__setitem__("params.latent_variances", -a["params.latent_variances"]),
         "latent variances"),  # fmt: skip
        (lambda h, a: a.__setitem__("params.means", a["params.means"].astype(np.complex128)),
         "dtype"),  # fmt: skip
        (lambda h, a: a.__setitem__("params.means", np.full(a["params.means"].shape, "x")),
         "dtype"),  # fmt: skip
        (lambda h, a: h.update(num_components="3"), "num_components"),
        (lambda h, a: h.update(history={"a": 1}), "history"),
        (lambda h, a: h["posterior"]["fields"].pop("active"), "fields"),
        (lambda h, a: h["posterior"]["fields"].update(extra={"array": "posterior.active"}),
         "fields"),  # fmt: skip
        (lambda h, a: h["posterior"]["fields"].update(active={"array": "params.means"}), "missing"),
        (lambda h, a: a.__setitem__("posterior.centres.mean", a["posterior.centres.mean"] * np.nan),
         "finite"),  # fmt: skip
        (lambda h, a: a.__setitem__("posterior.active", np.ones(5, bool)), "shape"),
    ],
)
def test_every_array_and_header_field_is_checked(tmp_path, edit, match):
    path = _with_posterior(tmp_path)
    with pytest.raises(InputError, match=match):
        load_model(_edit(path, tmp_path / "bad.npz", edit))


def test_a_single_array_is_not_a_model(tmp_path):
    np.save(tmp_path / "x.npy", np.zeros((3, 3)))
    with pytest.raises(InputError, match="single array"):
        load_model(tmp_path / "x.npy")
    (tmp_path / "d.npz").mkdir()
    with pytest.raises(FileNotFoundError):
        load_model(tmp_path / "d.npz")
