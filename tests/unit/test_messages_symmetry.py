"""Symmetry declarations and weak directions in PoseObservation / ObjectEstimate."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from messages import codec
from messages import types as m
from messages.covariance import gtsam_to_ros_cov, gtsam_to_ros_dirs
from messages.objects import list_object_models, load_object_model
from messages.se3 import exp_so3, make_T
from messages.typestore import typestore
from tests.support.msg_strategies import sample_objects

OBS = "PoseObservation"


def _obs(**kw) -> m.PoseObservation:
    return dataclasses.replace(sample_objects()[OBS], **kw)


def _roundtrip(o):
    return codec.decode(type(o), codec.encode(o))


@pytest.mark.parametrize("object_id", list_object_models())
def test_every_catalog_declaration_roundtrips(object_id):
    model = load_object_model(object_id)
    sym = m.Symmetry.of_model(model)
    assert sym.kind == model.symmetry
    out = _roundtrip(_obs(object_id=object_id, symmetry=sym)).symmetry
    assert out.kind == sym.kind
    assert len(out.transforms) == len(sym.transforms)
    for a, b in zip(out.transforms, sym.transforms, strict=True):
        np.testing.assert_allclose(a, b, atol=1e-12)
    if sym.kind == "continuous":
        np.testing.assert_allclose(out.axis, sym.axis, atol=1e-12)
    else:
        assert out.axis is None
    est = m.ObjectEstimate(1.0, object_id, np.eye(4), np.eye(6) * 1e-4, symmetry=sym)
    assert _roundtrip(est).symmetry.kind == sym.kind


def test_weak_directions_follow_the_covariance_convention():
    """A direction d and covariance C keep d^T C d across the boundary (same orthogonal map)."""
    rng = np.random.default_rng(3)
    T = make_T(exp_so3(rng.normal(size=3)), rng.normal(size=3))
    A = rng.normal(size=(6, 6))
    C = A @ A.T * 1e-4 + np.eye(6) * 1e-6
    d = rng.normal(size=6)
    d /= np.linalg.norm(d)
    out = _roundtrip(_obs(T_co=T, cov_co=C, weak_directions=d[None, :]))
    np.testing.assert_allclose(out.weak_directions, d[None, :], atol=1e-12)
    raw = typestore().deserialize_cdr(
        codec.encode(_obs(T_co=T, cov_co=C, weak_directions=d[None, :])), codec.msgtype_of(m.PoseObservation)
    )
    d_ros = np.asarray(raw.weak_directions)
    C_ros = np.asarray(raw.pose.covariance).reshape(6, 6)
    assert d_ros @ C_ros @ d_ros == pytest.approx(d @ C @ d, rel=1e-9)
    np.testing.assert_allclose(d_ros, gtsam_to_ros_dirs(T, d)[0], atol=1e-12)
    np.testing.assert_allclose(C_ros, gtsam_to_ros_cov(T, C), atol=1e-15)


def test_no_weak_directions_and_nan_diagnostics_roundtrip():
    out = _roundtrip(
        _obs(weak_directions=np.zeros((0, 6)), info_eig_ratio=float("nan"), view_support=float("nan"))
    )
    assert out.weak_directions.shape == (0, 6)
    assert np.isnan(out.info_eig_ratio) and np.isnan(out.view_support)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"symmetry": m.Symmetry("mirror")}, r"symmetry.kind must be one of"),
        ({"symmetry": m.Symmetry("none", (np.diag([-1.0, -1, 1, 1]),))}, r"kind none with transforms"),
        ({"symmetry": m.Symmetry("continuous")}, r"continuous needs an axis"),
        ({"symmetry": m.Symmetry("continuous", (), np.array([0.0, 0, 2]))}, r"unit 3-vector"),
        ({"symmetry": m.Symmetry("discrete", (np.eye(4) * 2,))}, r"pose"),
        ({"weak_directions": np.array([[1.0, 1, 0, 0, 0, 0]])}, r"weak_directions must be unit"),
        ({"weak_directions": np.full((1, 6), np.nan)}, r"weak_directions"),
        ({"weak_directions": np.eye(7)[:, :6]}, r"weak_directions: 7 > 6"),
        ({"info_eig_ratio": 1.5}, r"info_eig_ratio must be in \[0, 1\]"),
        ({"view_support": -0.1}, r"view_support must be in \[0, 1\]"),
    ],
    ids=[
        "kind",
        "none_with_S",
        "no_axis",
        "axis_norm",
        "S_not_rigid",
        "dir_norm",
        "dir_nan",
        "too_many",
        "eig",
        "sup",
    ],
)
def test_encode_rejects_bad_symmetry_and_diagnostics(kw, match):
    with pytest.raises(codec.MessageError, match=match):
        codec.encode(_obs(**kw))


def _wire(mutate) -> bytes:
    ts = typestore()
    mt = codec.msgtype_of(m.PoseObservation)
    r = ts.deserialize_cdr(codec.encode(sample_objects()[OBS]), mt)
    mutate(r)
    return bytes(ts.serialize_cdr(r, mt))


def _vec(x, y, z):
    return typestore().types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def _set(obj, name, value):
    object.__setattr__(obj, name, value)


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda r: _set(r.symmetry, "kind", 7), r"symmetry: unknown kind 7"),
        (lambda r: _set(r.symmetry, "axis", _vec(0.0, 0.0, 1.0)), r"axis must be zero unless CONTINUOUS"),
        (
            lambda r: (_set(r.symmetry, "kind", 2), _set(r.symmetry, "axis", _vec(0.0, 0.5, 0.0))),
            r"unit vector",
        ),
        (lambda r: _set(r.symmetry, "kind", 0), r"kind NONE with transforms"),
        (
            lambda r: _set(r.symmetry, "transforms", [codec._pose(np.eye(4))]),
            r"transforms\[0\] is the identity",
        ),
        (lambda r: _set(r, "weak_directions", np.ones(5)), r"K x 6 values"),
        (lambda r: _set(r, "weak_directions", np.full(6, 0.5)), r"unit vectors"),
        (lambda r: _set(r, "view_support", 3.0), r"view_support must be in"),
        (lambda r: _set(r, "info_eig_ratio", np.inf), r"info_eig_ratio must be in"),
    ],
    ids=["kind", "axis_set", "axis_norm", "none_with_S", "identity", "dir_len", "dir_norm", "sup", "eig"],
)
def test_decode_rejects_bad_symmetry_and_diagnostics(mutate, match):
    with pytest.raises(codec.MessageError, match=match):
        codec.decode(m.PoseObservation, _wire(mutate))
