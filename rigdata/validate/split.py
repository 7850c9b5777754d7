"""split.json of a recorded folder (and the split of a testbed meta.json): the train and test parts, lists of
existing sequence names, no name listed twice, no name in two parts (test data would leak into training)."""
from __future__ import annotations

from pathlib import Path

from .problems import Problems, schema_errors

__all__ = ["SPLIT_SCHEMA", "validate_split"]

#: JSON schema of split.json: {"train": [names], "test": [names]} (more parts allowed)
SPLIT_SCHEMA = {
    "type": "object", "required": ["train", "test"],
    "additionalProperties": {"type": "array", "items": {"type": "string"}},
}


def validate_split(split, names: list, path, problems: Problems | None = None) -> dict:
    """A split {part: [names]} checked: train and test present, lists of known names, no duplicate, no overlap."""
    own = problems is None
    if own:                           # called on its own: a testbed's meta.json (a recorded one passes its problems)
        problems = Problems(Path(path).parent, "testbed" if Path(path).name == "meta.json" else "recorded")
    errors = schema_errors(split, SPLIT_SCHEMA)
    for e in errors:
        problems.add(path, e)
    if not errors:
        known = set(names)
        seen: dict = {}
        for part, items in split.items():
            dup = sorted({n for n in items if items.count(n) > 1})
            if dup:
                problems.add(path, f"{part}: lists {dup[:5]} more than once")
            unknown = [n for n in items if n not in known]
            if unknown:
                problems.add(path, f"{part}: names sequences that do not exist: {unknown[:5]}")
            for n in dict.fromkeys(items):
                seen.setdefault(n, []).append(part)
        both = {n: parts for n, parts in seen.items() if len(parts) > 1}
        if both:
            ex = ", ".join(f"{n} ({' and '.join(p)})" for n, p in list(both.items())[:5])
            problems.add(path, f"{len(both)} sequence(s) in more than one part, e.g. {ex}: test data would leak "
                               "into training")
    if own:
        problems.raise_if_any()
    return split
