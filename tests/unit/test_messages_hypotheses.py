"""Near-symmetric hypotheses on the wire: PoseObservation's alternatives (pose + score each, the
primary's score) and ObjectEstimate's live hypotheses (pose + probability each, the primary's):
round trips, today's encoding plus empty arrays when there are none, and bad input refused."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from messages import codec
from messages import types as m
from messages.typestore import MSG_DIR, PROJECT_PACKAGE
from messages.validate import MessageError
from tests.support.msg_strategies import FAST, assert_pose_close, poses, replace, sample_objects, tampered

S = sample_objects()
finite = st.floats(-1e6, 1e6, allow_nan=False)


def _roundtrip(o):
    return codec.decode(type(o), codec.encode(o))


@FAST
@given(finite, st.lists(st.tuples(poses(), finite), max_size=m.MAX_HYPOTHESES))
def test_observation_alternatives_roundtrip(score, alts):
    o = replace(
        S["PoseObservation"], score=score, alternatives=tuple(m.AlternativePose(T, s) for T, s in alts)
    )
    out = _roundtrip(o)
    assert out.score == score
    assert len(out.alternatives) == len(alts)
    for a, (T, s) in zip(out.alternatives, alts, strict=True):
        assert a.score == s
        assert_pose_close(a.T_co, T, 1e-9, 1e-9)


@st.composite
def probability_splits(draw):
    """(p0, [p_k]) in [0, 1] summing to at most 1."""
    w = draw(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=m.MAX_HYPOTHESES + 1))
    total = max(sum(w), 1.0) * (1.0 + 1e-12)
    return w[0] / total, [x / total for x in w[1:]]


@FAST
@given(probability_splits(), st.data())
def test_estimate_hypotheses_roundtrip(split, data):
    p0, ps = split
    Ts = [data.draw(poses()) for _ in ps]
    o = replace(
        S["ObjectEstimate"],
        probability=p0,
        hypotheses=tuple(m.PoseHypothesis(T, p) for T, p in zip(Ts, ps, strict=True)),
    )
    out = _roundtrip(o)
    assert out.probability == p0
    assert [h.probability for h in out.hypotheses] == ps
    for h, T in zip(out.hypotheses, Ts, strict=True):
        assert_pose_close(h.T_bo, T, 1e-9, 1e-9)


def _without_hypothesis_fields(name: str) -> str:
    """Today's definition of a project type: its .msg file without the hypothesis block at its end."""
    text = (MSG_DIR / f"{name}.msg").read_text()
    marker = {"PoseObservation": "# Near-symmetric alternatives", "ObjectEstimate": "# Live hypotheses"}[name]
    assert marker in text
    return text[: text.index(marker)]


@pytest.mark.parametrize(
    ("name", "plain"),
    [
        ("PoseObservation", replace(S["PoseObservation"], score=0.0, alternatives=())),
        ("ObjectEstimate", replace(S["ObjectEstimate"], probability=1.0, hypotheses=())),
    ],
)
def test_without_hypotheses_encodes_as_before_plus_empty_fields(name, plain):
    """The CDR of a message without alternatives is the bytes the previous definition gives, then
    the new fields: the scalar (aligned to 8) and two empty sequences (a zero uint32 length each)."""
    old = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for p in sorted(MSG_DIR.glob("*.msg")):
        text = _without_hypothesis_fields(p.stem) if p.stem == name else p.read_text()
        types.update(get_types_from_msg(text, f"{PROJECT_PACKAGE}/msg/{p.stem}"))
    old.register(types)
    new_raw = codec.encode(plain)
    ros = codec._CODECS[type(plain)][1](plain)  # the rosbags message the encoder builds
    old_msg = old.types[f"{PROJECT_PACKAGE}/msg/{name}"](
        **{f: getattr(ros, f) for f in old.types[f"{PROJECT_PACKAGE}/msg/{name}"].__dataclass_fields__}
    )
    old_raw = bytes(old.serialize_cdr(old_msg, f"{PROJECT_PACKAGE}/msg/{name}"))
    assert new_raw[: len(old_raw)] == old_raw
    tail = new_raw[len(old_raw) :]
    pad = (-(len(old_raw) - 4)) % 8  # CDR aligns from after the 4-byte encapsulation header
    scalar = np.float64(0.0 if name == "PoseObservation" else 1.0).tobytes()
    assert tail == b"\x00" * pad + scalar + b"\x00" * 8


def _many(field_poses: str, field_values: str, n: int, v: float):
    def mutate(r):
        setattr(r, field_poses, [getattr(r, field_poses)[0]] * n)
        setattr(r, field_values, np.full(n, v))

    return mutate


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda r: setattr(r, "score", np.nan), r"score must be finite"),
        (lambda r: setattr(r, "score", np.inf), r"score must be finite"),
        (
            lambda r: setattr(r, "alternative_scores", np.array([np.nan])),
            r"alternative_scores\[0\] must be finite",
        ),
        (lambda r: setattr(r, "alternative_scores", np.array([1.0, 2.0])), r"1 poses and 2 values"),
        (lambda r: setattr(r, "alternative_scores", np.zeros(0)), r"1 poses and 0 values"),
        (
            _many("alternative_poses", "alternative_scores", m.MAX_HYPOTHESES + 1, -1.0),
            r"17 poses and 17 values",
        ),
    ],
)
def test_observation_bad_alternatives_rejected(mutate, match):
    with pytest.raises(MessageError, match=match):
        codec.decode(m.PoseObservation, tampered(S["PoseObservation"], mutate))


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda r: setattr(r, "probability", 1.5), r"probability must be in \[0, 1\], got 1.5"),
        (lambda r: setattr(r, "probability", -0.1), r"probability must be in \[0, 1\]"),
        (lambda r: setattr(r, "probability", np.nan), r"probability must be in \[0, 1\], got nan"),
        (
            lambda r: setattr(r, "hypothesis_probabilities", np.array([np.inf])),
            r"probabilities\[0\] must be in",
        ),
        (
            lambda r: setattr(r, "hypothesis_probabilities", np.array([0.5])),
            r"probabilities sum to 1.200000 > 1",
        ),
        (lambda r: setattr(r, "hypothesis_probabilities", np.array([0.1, 0.1])), r"1 poses and 2 values"),
        (_many("hypothesis_poses", "hypothesis_probabilities", m.MAX_HYPOTHESES + 1, 0.01), r"17 poses"),
    ],
)
def test_estimate_bad_hypotheses_rejected(mutate, match):
    with pytest.raises(MessageError, match=match):
        codec.decode(m.ObjectEstimate, tampered(S["ObjectEstimate"], mutate))


@pytest.mark.parametrize(
    ("obj", "match"),
    [
        (replace(S["PoseObservation"], score=np.nan), r"score must be finite"),
        (
            replace(S["PoseObservation"], alternatives=(m.AlternativePose(np.eye(4), np.inf),)),
            r"alternative score must be finite",
        ),
        (
            replace(S["PoseObservation"], alternatives=(m.AlternativePose(np.eye(4), 0.0),) * 17),
            r"alternatives: 17 > 16",
        ),
        (
            replace(S["PoseObservation"], alternatives=(m.AlternativePose(2.0 * np.eye(4), 0.0),)),
            r"pose is not rigid",
        ),
        (replace(S["ObjectEstimate"], probability=1.2, hypotheses=()), r"probability must be in \[0, 1\]"),
        (
            replace(S["ObjectEstimate"], hypotheses=(m.PoseHypothesis(np.eye(4), 0.31),)),
            r"probabilities sum to 1.010000 > 1",
        ),
        (
            replace(S["ObjectEstimate"], hypotheses=(m.PoseHypothesis(np.eye(4), 0.0),) * 17),
            r"hypotheses: 17",
        ),
    ],
)
def test_encode_bad_hypotheses_is_message_error(obj, match):
    with pytest.raises(MessageError, match=match):
        codec.encode(obj)
