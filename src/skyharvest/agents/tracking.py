"""What a run reports as it goes: a structured log (``events.jsonl``) and optional TensorBoard scalars.

``events.jsonl`` holds one JSON object per real episode (``pandas.read_json(path, lines=True)`` reads
it): the greedy flight's score after it and ``flown_score``, the score of the flight it flew. It is
rewritten atomically after every episode; on resume the rows of episodes after the checkpoint (flown
before a kill, then flown again) are dropped first, so it holds exactly the episodes of the result,
never a duplicate. Rows read back are checked (``experiments.records.check_event``): a
torn, foreign or out-of-range row is dropped, and given the checkpoint's curve, a row that disagrees with
it is replaced by one rebuilt from the curve (its ``seconds`` unknown: null). TensorBoard scalars (``tb/``,
needs the ``tensorboard`` extra) are written with ``purge_step`` on resume for the same reason.
"""

from __future__ import annotations

import json
from pathlib import Path

from .._io import atomic_write_text, read_regular_bytes
from ..errors import SkyharvestError

EVENTS = "events.jsonl"


def event_row(method: str, seed: int, entry: dict, seconds: float | None) -> dict:
    """The log row of one curve entry (the one definition of a row's fields)."""
    return {"method": method, "seed": seed, "real_episodes": entry["real_episodes"], "score": entry["score"],
            "expected_data": entry["expected_data"], "steps": len(entry["actions"]),
            "flown_score": entry["flown_score"], "localization_error_m": entry.get("localization_error_m"),
            "seconds": seconds}


class RunTracker:
    def __init__(self, out: Path | None, method: str, seed: int, tensorboard: bool = False, first_episode: int = 1,
                 curve: list[dict] | None = None):
        self.out, self.method, self.seed = out, method, seed
        self.rows = self._earlier_rows(first_episode, curve) if out is not None else []
        self.writer = None
        if tensorboard:
            if out is None:
                raise SkyharvestError("`tensorboard=True` needs `out` (the scalars go to OUT/tb)")
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise SkyharvestError("`tensorboard=True` needs tensorboard: pip install 'skyharvest[tensorboard]'") from None
            self.writer = SummaryWriter(str(out / "tb"), purge_step=first_episode)

    def _earlier_rows(self, first_episode: int, curve: list[dict] | None) -> list[str]:
        """The logged rows of episodes before ``first_episode``, one per episode in order; a torn, foreign
        or invalid line is dropped. With ``curve`` (the checkpoint's), every earlier episode gets a row:
        the logged one if it agrees with the curve, else one rebuilt from it."""
        from ..experiments.records import check_event

        path = Path(self.out) / EVENTS
        if first_episode <= 1 or not (path.exists() or path.is_symlink()):
            return []
        data = read_regular_bytes(path, "run log")  # a FIFO or an oversized file: one line, never a hang
        logged: dict[int, dict] = {}
        for n, line in enumerate(data.decode("utf-8", errors="replace").splitlines(), 1):  # non-UTF-8: foreign
            try:
                row = check_event(json.loads(line), f"{path}: line {n}")
            except (ValueError, RecursionError, SkyharvestError):  # JSONDecodeError is a ValueError
                continue
            e = row["real_episodes"]
            if e < first_episode and row["method"] == self.method and row["seed"] == self.seed:
                logged.setdefault(e, row)
        if curve is None:
            return [json.dumps(logged[e]) for e in sorted(logged)]
        rows = []
        for entry in curve[: first_episode - 1]:
            want = event_row(self.method, self.seed, entry, None)
            got = logged.get(entry["real_episodes"])
            same = got is not None and all(got[k] == want[k] for k in want if k != "seconds")
            rows.append(json.dumps(got if same else want))
        return rows

    def episode(self, entry: dict, seconds: float) -> None:
        """Log one real episode's curve entry and the run's wall-clock seconds so far."""
        if self.out is not None:
            self.rows.append(json.dumps(event_row(self.method, self.seed, entry, seconds)))
            atomic_write_text(self.out / EVENTS, "\n".join(self.rows) + "\n", overwrite=True)
        if self.writer is not None:
            e = entry["real_episodes"]
            self.writer.add_scalar("score", entry["score"], e)
            self.writer.add_scalar("expected_data", entry["expected_data"], e)
            self.writer.add_scalar("flown_score", entry["flown_score"], e)
            loc = entry.get("localization_error_m")
            if loc:
                self.writer.add_scalar("localization_error_m/median", sorted(loc)[len(loc) // 2], e)
                self.writer.add_scalar("localization_error_m/max", max(loc), e)
            self.writer.add_scalar("seconds", seconds, e)
            self.writer.flush()

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()
