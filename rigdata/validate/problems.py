"""The collector of a validation pass: problems found so far, grouped by message, raised as one DatasetError.

Every check of :mod:`rigdata.validate` adds 'file: field: what' lines to a :class:`Problems` instead of raising,
so that one error lists everything wrong with a folder.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

from ..storage import DatasetError

__all__ = ["Problems", "MAX_PROBLEMS", "schema_errors", "read_json_object"]

MAX_PROBLEMS = 30              # problems listed in one error message


class Problems:
    """Problems found so far, each 'file: field: what' (paths relative to the dataset root).

    The same message about several files (a problem of every frame) is reported once, with its count."""

    def __init__(self, root: Path, kind: str = "recorded"):
        self.root = root
        self.kind = kind
        self.groups: dict[str, list[str]] = {}       # message -> files, in the order found
        self.n = 0

    def add(self, path, message: str) -> None:
        try:
            rel = Path(path).relative_to(self.root)
        except ValueError:
            rel = Path(path)
        self.groups.setdefault(message, []).append(str(rel))
        self.n += 1

    def __len__(self) -> int:
        """The number of problems found (each file counted)."""
        return self.n

    @property
    def distinct(self) -> int:
        """The number of distinct problems (one message about many files counts once)."""
        return len(self.groups)

    @property
    def items(self) -> list[str]:
        """The problems as lines: 'file: message', or 'file (and N more alike: ...): message'."""
        out = []
        for message, files in self.groups.items():
            if len(files) == 1:
                out.append(f"{files[0]}: {message}")
                continue
            seqs = {f.split("/")[1] for f in files if f.startswith("sequences/") and f.count("/") >= 2}
            where = f", in {len(seqs)} sequences" if len(seqs) > 1 else ""
            out.append(f"{files[0]} (and {len(files) - 1} more alike: {len(files)} in all{where}): {message}")
        return out

    def raise_if_any(self) -> None:
        if not self.groups:
            return
        items = self.items
        shown = items[:MAX_PROBLEMS]
        more = f"\n  ... and {len(items) - MAX_PROBLEMS} more" if len(items) > MAX_PROBLEMS else ""
        raise DatasetError(f"{self.root}: {self.kind} dataset refused, {len(items)} problem"
                           f"{'s' if len(items) > 1 else ''}:\n  - " + "\n  - ".join(shown) + more)


def schema_errors(obj, schema) -> list[str]:
    """The JSON-schema violations of obj as lines 'where: what' (missing keys grouped per object)."""
    import jsonschema
    out, required = [], {}
    validator = jsonschema.Draft202012Validator(schema)
    for e in sorted(validator.iter_errors(obj), key=lambda e: [str(p) for p in e.absolute_path]):
        where = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in e.absolute_path).lstrip(".")
        msg = e.message
        if e.validator == "required":
            required.setdefault(where, []).append(re.sub(r"^'(.*)' is a required property$", r"\1", msg))
            continue
        if e.validator == "additionalProperties":
            allowed = sorted(e.schema.get("properties", {}))
            msg += f" (allowed: {', '.join(allowed)})"
        out.append(f"{where or 'top level'}: {msg}")
    return [f"{where or 'top level'}: missing keys {keys}" for where, keys in required.items()] + out


def read_json_object(path: Path, problems: Problems) -> dict | None:
    """The JSON object in path, or None after adding why it cannot be read to problems."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        problems.add(path, "file not found")
        return None
    except (OSError, UnicodeDecodeError) as e:
        problems.add(path, f"unreadable ({e})")
        return None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        problems.add(path, f"corrupt or truncated JSON ({e})")
        return None
    if not isinstance(obj, dict):
        problems.add(path, f"expected a JSON object, got {type(obj).__name__}")
        return None
    return obj
