"""`ObsMap`: which of dexdash's observations a policy server gets, under which keys.

`--policy_obs_map` (`policy_obs_map` in a spec or job) is a JSON object whose keys are
dexdash observation keys and whose values say what the server gets:

- `"server_key"`: the observation as it is, under that key;
- `{"key": "server_key", "resize": [H, W]}`: an image (H, W, 3) resized to H x W with
  openpi's `image_tools.resize_with_pad` (aspect kept, zero-padded) and sent as uint8;
- `{"key": "server_key", "const": VALUE}`: VALUE (a string or a number) on every step,
  whatever the observation (openpi's `"prompt"`); its dexdash key is only a label.

Without a map (the default) every observation is sent under its own dexdash key. With one,
only the mapped entries are sent. The first request of an episode also carries
`SEED_KEY` (the episode's seed), which `dexdash serve-policy` uses to seed the episode's
noise; other servers ignore a key they do not read.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from dexdash.errors import SpecError

__all__ = ["SEED_KEY", "MapEntry", "ObsMap"]

SEED_KEY = "dexdash/seed"  # the episode's seed, on its first request only
MAX_RESIZE = 4096


@dataclass(frozen=True)
class MapEntry:
    """One mapped observation: sent under `key`, resized to `resize` (H, W), or `const`."""

    key: str
    resize: tuple[int, int] | None = None
    const: str | float | int | None = None


def _entry(name: str, value: Any) -> MapEntry:
    where = f"--policy_obs_map {name!r}"
    if isinstance(value, str) and value:
        return MapEntry(value)
    if not isinstance(value, Mapping):
        raise SpecError(
            f'{where}: expected a server key or {{"key": ..., "resize": [H, W]}} or '
            f'{{"key": ..., "const": ...}}; got {value!r}'
        )
    unknown = sorted(set(value) - {"key", "resize", "const"})
    if unknown:
        raise SpecError(
            f"{where}: unknown field(s) {', '.join(unknown)}; valid: key, resize, const"
        )
    key = value.get("key")
    if not isinstance(key, str) or not key:
        raise SpecError(f"{where}: 'key' must be the server's key (a non-empty string)")
    resize, const = value.get("resize"), value.get("const")
    if resize is not None and const is not None:
        raise SpecError(f"{where}: give 'resize' or 'const', not both")
    if const is not None:
        if isinstance(const, bool) or not isinstance(const, str | int | float):
            raise SpecError(f"{where}: 'const' must be a string or a number; got {const!r}")
        return MapEntry(key, const=const)
    if resize is None:
        return MapEntry(key)
    if (
        not isinstance(resize, list | tuple)
        or len(resize) != 2
        or not all(
            isinstance(d, int) and not isinstance(d, bool) and 1 <= d <= MAX_RESIZE for d in resize
        )
    ):
        raise SpecError(f"{where}: 'resize' must be [H, W], each 1..{MAX_RESIZE}; got {resize!r}")
    return MapEntry(key, resize=(int(resize[0]), int(resize[1])))


@dataclass(frozen=True)
class ObsMap:
    """A parsed `--policy_obs_map` (see the module docstring); `entries` empty: identity."""

    entries: tuple[tuple[str, MapEntry], ...] = ()

    @classmethod
    def parse(cls, value: Any) -> ObsMap:
        """From the JSON text, a mapping or None (identity); SpecError naming the entry."""
        if value is None:
            return cls()
        if isinstance(value, ObsMap):
            return value
        from dexdash.options.values import json_object

        value = json_object(
            "--policy_obs_map", value, example='{"agentview_image": "observation/image"}'
        )
        entries = []
        for name, item in value.items():
            if not isinstance(name, str) or not name:
                raise SpecError(f"--policy_obs_map keys must be dexdash obs keys; got {name!r}")
            entries.append((name, _entry(name, item)))
        keys = [e.key for _, e in entries]
        twice = sorted({k for k in keys if keys.count(k) > 1})
        if twice:
            raise SpecError(f"--policy_obs_map sends several entries to {', '.join(twice)}")
        return cls(tuple(entries))

    def to_json(self) -> dict[str, Any] | None:
        """The map as `parse` takes it (None for the identity)."""
        if not self.entries:
            return None
        out: dict[str, Any] = {}
        for name, e in self.entries:
            if e.resize is None and e.const is None:
                out[name] = e.key
            elif e.const is not None:
                out[name] = {"key": e.key, "const": e.const}
            else:
                out[name] = {"key": e.key, "resize": list(e.resize or ())}
        return out

    def apply(self, obs: Mapping[str, Any]) -> dict[str, Any]:
        """The request of one observation (a ValueError names a key the env lacks)."""
        if not self.entries:
            return {k: np.asarray(v) for k, v in obs.items()}
        out: dict[str, Any] = {}
        for name, entry in self.entries:
            if entry.const is not None:
                out[entry.key] = entry.const
                continue
            if name not in obs:
                raise ValueError(
                    f"--policy_obs_map maps {name!r}, which the env does not observe; it "
                    f"observes: {', '.join(sorted(obs))}"
                )
            value = np.asarray(obs[name])
            if entry.resize is not None:
                value = _resized(name, value, entry.resize)
            out[entry.key] = value
        return out


def _resized(name: str, image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    if image.ndim != 3 or image.shape[-1] != 3:
        raise ValueError(
            f"--policy_obs_map resizes {name!r}, which is not an (H, W, 3) image: {image.shape}"
        )
    from openpi_client import image_tools

    return image_tools.resize_with_pad(image_tools.convert_to_uint8(image), *size)
