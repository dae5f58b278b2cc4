"""`AgentRef`: every agent form parses to its kind and target; bad ones are refused."""

from __future__ import annotations

from pathlib import Path

import pytest

from dexdash.errors import CheckpointError
from dexdash.policy.agents.ref import AGENT_FORMS, CHECKPOINT_KINDS, KINDS, AgentRef


@pytest.mark.parametrize(
    ("text", "kind", "target", "needs_torch"),
    [
        ("runs/model_epoch_20.pth", "checkpoint", "runs/model_epoch_20.pth", True),
        ("demo", "demo", "demo", True),
        ("expert", "expert", "expert", False),
        ("replay:data/demos.hdf5", "replay", "data/demos.hdf5", False),
        ("https://example.org/dp.pth", "url", "https://example.org/dp.pth", True),
        ("http://example.org/dp.pth", "url", "http://example.org/dp.pth", True),
        ("hf://lab/policies@v1/dp.pth", "hf", "hf://lab/policies@v1/dp.pth", True),
        ("upload:0123456789ab_dp.pth", "upload", "0123456789ab_dp.pth", True),
        ("ws://gpu-box:8000", "policy_server", "ws://gpu-box:8000", False),
        ("wss://gpu-box:8443", "policy_server", "wss://gpu-box:8443", False),
    ],
)
def test_every_form_parses_to_its_kind(text, kind, target, needs_torch):
    ref = AgentRef.parse(text)
    assert (ref.kind, ref.target, ref.text, str(ref)) == (kind, target, text, text)
    assert ref.kind in KINDS
    assert ref.needs_torch is needs_torch
    assert ref.is_checkpoint is (kind in CHECKPOINT_KINDS)
    assert ref.describe() and (target in ref.describe() or kind in ("demo", "expert"))


def test_a_path_object_and_the_local_files():
    ref = AgentRef.parse(Path("models") / "bc.pth")
    assert ref.kind == "checkpoint" and ref.local_path == Path("models/bc.pth")
    assert AgentRef.parse("replay:d.hdf5").local_path == Path("d.hdf5")
    assert AgentRef.parse("demo").local_path is None
    assert AgentRef.parse("https://x.org/a.pth").local_path is None


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "an agent is one of"),
        ("replay:", "expected replay:<dataset.hdf5>"),
        ("upload:", "expected upload:<id>"),
    ],
)
def test_bad_agents_are_refused_naming_the_forms(text, message):
    with pytest.raises(CheckpointError, match=message):
        AgentRef.parse(text)


def test_the_forms_list_every_kind():
    assert len(AGENT_FORMS) == len(KINDS)
