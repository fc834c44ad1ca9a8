"""What a run reports as it goes: a structured log (``events.jsonl``) and optional TensorBoard scalars.

``events.jsonl`` holds one JSON object per real episode (``pandas.read_json(path, lines=True)`` reads
it). It is rewritten atomically after every episode from the run's own curve, so after a kill and a
resume it holds exactly the episodes of the result, never a duplicate. TensorBoard scalars (``tb/``,
needs the ``tensorboard`` extra) are written with ``purge_step`` on resume for the same reason.
"""

from __future__ import annotations

import json
from pathlib import Path

from .._io import atomic_write_text
from ..errors import SkyharvestError

EVENTS = "events.jsonl"


class RunTracker:
    def __init__(self, out: Path | None, method: str, seed: int, tensorboard: bool = False, first_episode: int = 1):
        self.out, self.method, self.seed = out, method, seed
        self.writer = None
        if tensorboard:
            if out is None:
                raise SkyharvestError("--tensorboard needs --out (the scalars go to OUT/tb)")
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise SkyharvestError("--tensorboard needs tensorboard: pip install 'skyharvest[tensorboard]'") from None
            self.writer = SummaryWriter(str(out / "tb"), purge_step=first_episode)

    def episode(self, curve: list[dict], seconds: float) -> None:
        entry = curve[-1]
        if self.out is not None:
            lines = [json.dumps(self._row(c)) for c in curve[:-1]]
            lines.append(json.dumps({**self._row(entry), "seconds": seconds}))
            atomic_write_text(self.out / EVENTS, self._merge(lines), overwrite=True)
        if self.writer is not None:
            e = entry["real_episodes"]
            self.writer.add_scalar("score", entry["score"], e)
            self.writer.add_scalar("expected_data", entry["expected_data"], e)
            loc = entry.get("localization_error_m")
            if loc:
                self.writer.add_scalar("localization_error_m/median", sorted(loc)[len(loc) // 2], e)
                self.writer.add_scalar("localization_error_m/max", max(loc), e)
            self.writer.add_scalar("seconds", seconds, e)
            self.writer.flush()

    def _row(self, c: dict) -> dict:
        return {"method": self.method, "seed": self.seed, "real_episodes": c["real_episodes"], "score": c["score"],
                "expected_data": c["expected_data"], "steps": len(c["actions"]),
                "localization_error_m": c.get("localization_error_m")}

    def _merge(self, lines: list[str]) -> str:
        """Keep the wall-clock seconds already logged for earlier episodes."""
        old = {}
        path = self.out / EVENTS
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    d = json.loads(line)
                    old[d["real_episodes"]] = d.get("seconds")
                except (json.JSONDecodeError, KeyError, TypeError):
                    continue
        out = []
        for line in lines:
            d = json.loads(line)
            if "seconds" not in d and old.get(d["real_episodes"]) is not None:
                d["seconds"] = old[d["real_episodes"]]
            out.append(json.dumps(d))
        return "\n".join(out) + "\n"

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
