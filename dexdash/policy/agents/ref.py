"""`AgentRef`: the one parser of `--agent` strings.

An agent string names what acts in the episodes:

| form | kind | what |
| --- | --- | --- |
| a path (`model.pth`) | `checkpoint` | a robomimic checkpoint file, opened safely |
| `demo`, `demo_vision`, `demo_packaging` | `demo` | a policy bundled with dexdash (`DEMO_ABOUT`) |
| `expert` | `expert` | the scripted expert of the task (reads the simulator state) |
| `replay:<dataset.hdf5>` | `replay` | demo `i`'s recorded actions in episode `i` |
| `http(s)://...` | `url` | a checkpoint downloaded once into the cache |
| `hf://<owner>/<repo>[@<rev>]/<file>` | `hf` | a checkpoint from the Hugging Face Hub |
| `hf://<owner>/<repo>[@<rev>]` | `hf_repo` | a LeRobot policy in the local Hugging Face cache |
| `upload:<id>` | `upload` | a checkpoint uploaded to the server (`POST /api/checkpoints`) |
| `ws://` / `wss://HOST:PORT` | `policy_server` | a policy served over the openpi protocol |

Parsing reads nothing and imports nothing heavy; whether the file exists, and what it holds,
is the loader's business (`dexdash.policy.agents.loader`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from dexdash.errors import CheckpointError
from dexdash.policy.lerobot.hub import is_repo_spec

__all__ = [
    "AGENT_FORMS",
    "CHECKPOINT_KINDS",
    "DEMO",
    "DEMO_ABOUT",
    "DEMO_FILES",
    "DEMO_PACKAGING",
    "DEMO_VISION",
    "EXPERT",
    "KINDS",
    "AgentRef",
]

DEMO = "demo"
DEMO_VISION = "demo_vision"
DEMO_PACKAGING = "demo_packaging"
# The bundled demos: their agent names, their files in dexdash/assets and what they are.
DEMO_FILES = {
    DEMO: "demo_lift_box.pth",
    DEMO_VISION: "demo_vision_lift_box.pth",
    DEMO_PACKAGING: "demo_packaging.pth",
}
DEMO_ABOUT = {
    DEMO: "diffusion policy for lift_box",
    DEMO_VISION: "point-cloud diffusion policy for lift_box that sees no object pose",
    DEMO_PACKAGING: "bimanual diffusion policy for packaging",
}
EXPERT = "expert"
REPLAY_PREFIX = "replay:"
UPLOAD_PREFIX = "upload:"
HF_PREFIX = "hf://"
URL_PREFIXES = ("http://", "https://")
POLICY_SERVER_PREFIXES = ("ws://", "wss://")

KINDS = (
    "checkpoint", "demo", "expert", "replay", "url", "hf", "hf_repo", "upload", "policy_server",
)  # fmt: skip
# The kinds that are a checkpoint file or LeRobot policy folder once found (they need torch).
CHECKPOINT_KINDS = ("checkpoint", "demo", "url", "hf", "hf_repo", "upload")
AGENT_FORMS = (
    "a .pth checkpoint path",
    "a bundled demo (" + ", ".join(f"'{name}'" for name in DEMO_FILES) + ")",
    "'expert'",
    "'replay:<dataset.hdf5>'",
    "an http(s):// URL",
    "'hf://<owner>/<repo>/<file>'",
    "'hf://<owner>/<repo>[@<rev>]' (a LeRobot policy in the local Hugging Face cache)",
    "'upload:<id>' (a server's uploaded checkpoint)",
    "'ws://HOST:PORT' (a policy server)",
)

_DESCRIPTIONS = {
    "checkpoint": "checkpoint {target}",
    "demo": "the bundled demo policy {target} (a {about})",
    "expert": "the scripted expert of the task",
    "replay": "replay of the demos in {target}",
    "url": "checkpoint downloaded from {target}",
    "hf": "checkpoint {target} from the Hugging Face Hub",
    "hf_repo": "LeRobot policy {target} from the local Hugging Face cache",
    "upload": "uploaded checkpoint {target}",
    "policy_server": "the policy served at {target}",
}


@dataclass(frozen=True)
class AgentRef:
    """A parsed agent string: `text` as given, its `kind` (one of `KINDS`) and `target`
    (the path, dataset, URL, `hf://` spec, upload id or server address it names)."""

    text: str
    kind: str
    target: str

    @classmethod
    def parse(cls, agent: str | os.PathLike[str]) -> AgentRef:
        """Parse an agent string; a `CheckpointError` for an empty one or an empty target."""
        text = os.fspath(agent) if isinstance(agent, os.PathLike) else agent
        if not isinstance(text, str) or not text:
            raise CheckpointError(
                str(agent), f"not an agent; an agent is one of: {', '.join(AGENT_FORMS)}"
            )
        if text in DEMO_FILES:
            return cls(text, "demo", text)
        if text == EXPERT:
            return cls(text, "expert", EXPERT)
        for prefix, kind, form in (
            (REPLAY_PREFIX, "replay", "replay:<dataset.hdf5>"),
            (UPLOAD_PREFIX, "upload", "upload:<id> (see GET /api/checkpoints)"),
        ):
            if text.startswith(prefix):
                target = text[len(prefix) :]
                if not target:
                    raise CheckpointError(text, f"expected {form}")
                return cls(text, kind, target)
        if text.startswith(URL_PREFIXES):
            return cls(text, "url", text)
        if text.startswith(HF_PREFIX):
            return cls(text, "hf_repo" if is_repo_spec(text) else "hf", text)
        if text.startswith(POLICY_SERVER_PREFIXES):
            return cls(text, "policy_server", text)
        return cls(text, "checkpoint", text)

    @property
    def is_checkpoint(self) -> bool:
        """Whether the agent is a robomimic checkpoint file (local, bundled or fetched)."""
        return self.kind in CHECKPOINT_KINDS

    @property
    def needs_torch(self) -> bool:
        """Whether acting needs torch (its import costs seconds in a fresh process)."""
        return self.is_checkpoint

    @property
    def local_path(self) -> Path | None:
        """The file a `checkpoint` or `replay` agent names on this machine; None otherwise."""
        return Path(self.target) if self.kind in ("checkpoint", "replay") else None

    def describe(self) -> str:
        """A short description, e.g. "checkpoint runs/model.pth"."""
        return _DESCRIPTIONS[self.kind].format(
            target=self.target, about=DEMO_ABOUT.get(self.target)
        )

    def __str__(self) -> str:
        return self.text
