"""The settings reference (docs/settings.md) as `sweeploc stages --markdown` prints it, made
from each stage's declared settings, so the docs cannot drift from the code."""

from __future__ import annotations

import json
from typing import Any

HEADER = """# Stage settings

Every setting of every installed stage, as the stages declare them (`sweeploc stages
--markdown` prints this page; a test keeps docs/settings.md equal to it). Set one with
`--set KIND.KEY=VALUE` ([commands.md](commands.md#stage-choice---stage-and---set)) or
`settings={"KIND": {"KEY": VALUE}}` from Python ([python-api.md](python-api.md)); what each
stage does is in [stages.md](stages.md). `*` marks the default of each kind.
"""


def settings_markdown(rows: list[dict[str, Any]]) -> str:
    parts = [HEADER]
    for row in rows:
        star = " *" if row["default"] else ""
        parts.append(f"\n## {row['kind']}={row['name']}{star}\n\n{row['description']}\n")
        facts = [f"version {row['version']}", f"preference {row['preference']}"]
        if row["family"]:
            facts.append(f"needs the site's `{row['family']}` build")
        if row["uses"]:
            facts.append("reads " + ", ".join(row["uses"]))
        parts.append(f"\n{'; '.join(facts)}; `{row['module']}`.\n")
        if not row["settings"]:
            parts.append("\nNo settings.\n")
            continue
        parts.append("\n| setting | default | allowed | meaning |\n|---|---|---|---|\n")
        for s in row["settings"]:
            allowed = s["range"] or _kind_of(s["default"])
            if isinstance(s["default"], str) and s["range"]:  # a text setting's choices
                allowed = ", ".join(f'`"{choice}"`' for choice in s["range"].split("|"))
            meaning = " ".join(s["help"].split()).replace("|", "\\|")
            parts.append(
                f"| `{s['name']}` | `{json.dumps(s['default'])}` | {allowed} | {meaning} |\n"
            )
    return "".join(parts)


def _kind_of(default: Any) -> str:
    if isinstance(default, bool):
        return "true, false"
    if isinstance(default, int | float):
        return "a number"
    if isinstance(default, str):
        return "text"
    return "see the stage"
