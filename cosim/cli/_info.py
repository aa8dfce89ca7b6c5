"""The command ``scenarios``: the shipped scenarios and their descriptions."""

from __future__ import annotations

import argparse

from ._outcome import Outcome

__all__ = ["cmd_scenarios"]


def cmd_scenarios(_args: argparse.Namespace, _outcome: Outcome) -> int:
    """``waterflood scenarios``: one line per shipped scenario (its name and description)."""
    import tomllib

    from ..scenario import shipped_scenarios

    shipped = shipped_scenarios()
    width = max((len(n) for n in shipped), default=4)
    print(f"{'name':<{width}}  description")
    for name, path in shipped.items():
        try:
            desc = str(tomllib.loads(path.read_text(encoding="utf-8")).get("description", ""))
        except (OSError, tomllib.TOMLDecodeError) as exc:
            desc = f"(unreadable: {exc})"
        print(f"{name:<{width}}  {desc}")
    print("\nrun one with: waterflood run NAME (a path to a scenario file works too)")
    return 0
