"""What a run reports as it goes: a structured log (``events.jsonl``) and optional TensorBoard scalars.

``events.jsonl`` holds one JSON object per real episode (``pandas.read_json(path, lines=True)`` reads
it). It is rewritten atomically after every episode; on resume the rows of episodes after the
checkpoint (flown before a kill, then flown again) are dropped first, so it holds exactly the episodes
of the result, never a duplicate. TensorBoard scalars (``tb/``, needs the ``tensorboard`` extra) are
written with ``purge_step`` on resume for the same reason.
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
        self.rows = self._earlier_rows(first_episode) if out is not None else []
        self.writer = None
        if tensorboard:
            if out is None:
                raise SkyharvestError("`tensorboard=True` needs `out` (the scalars go to OUT/tb)")
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise SkyharvestError("`tensorboard=True` needs tensorboard: pip install 'skyharvest[tensorboard]'") from None
            self.writer = SummaryWriter(str(out / "tb"), purge_step=first_episode)

    def _earlier_rows(self, first_episode: int) -> list[str]:
        """The logged rows of episodes before ``first_episode`` (a torn or foreign line is dropped)."""
        path = self.out / EVENTS
        if first_episode <= 1 or not path.exists():
            return []
        rows = []
        for line in path.read_text(errors="replace").splitlines():  # bytes that are not UTF-8: a foreign line
            try:
                if json.loads(line)["real_episodes"] < first_episode:
                    rows.append(line)
            except (ValueError, KeyError, TypeError, RecursionError):  # JSONDecodeError is a ValueError
                continue
        return rows

    def episode(self, entry: dict, seconds: float) -> None:
        """Log one real episode's curve entry and the run's wall-clock seconds so far."""
        if self.out is not None:
            self.rows.append(json.dumps({
                "method": self.method, "seed": self.seed, "real_episodes": entry["real_episodes"],
                "score": entry["score"], "expected_data": entry["expected_data"], "steps": len(entry["actions"]),
                "localization_error_m": entry.get("localization_error_m"), "seconds": seconds}))
            atomic_write_text(self.out / EVENTS, "\n".join(self.rows) + "\n", overwrite=True)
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

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
