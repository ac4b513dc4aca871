"""Markdown tables in the layout of the paper's Table 1 (SR/AT/CR) and Table 2 (MTE).

``results`` maps a row name (policy variant or baseline) to ``{setting: metrics}`` where
``metrics`` is the dict of :func:`guide.eval.metrics.summarize`.
"""

from __future__ import annotations

from collections.abc import Mapping

SETTING_ORDER = ("cluttered-easy", "cluttered-hard", "maze-easy", "maze-hard")
_HEAD = {
    "cluttered-easy": "Cluttered easy",
    "cluttered-hard": "Cluttered hard",
    "maze-easy": "Maze easy",
    "maze-hard": "Maze hard",
}


def _fmt(value: float | None, digits: int = 2) -> str:
    if value is None:
        return "--"
    return f"{value:.{digits}f}"


def _digits(key: str) -> int:
    """Percentages with one decimal (as the paper prints them), everything else with two."""
    return 1 if key in ("sr", "cr") else 2


def _settings(results: Mapping[str, Mapping[str, Mapping]]) -> list[str]:
    present = {s for row in results.values() for s in row}
    ordered = [s for s in SETTING_ORDER if s in present]
    return ordered + sorted(present - set(ordered))


def _table(results, columns: tuple[tuple[str, str], ...]) -> str:
    settings = _settings(results)
    head1 = "| Policy |" + "".join(
        f" {_HEAD.get(s, s)} |" + " |" * (len(columns) - 1) for s in settings
    )
    head2 = "| |" + "".join(f" {label} |" for _ in settings for label, _key in columns)
    sep = "|---|" + "---|" * (len(columns) * len(settings))
    lines = [head1, head2, sep]
    for name, row in results.items():
        cells = []
        for s in settings:
            metrics = row.get(s, {})
            cells += [_fmt(metrics.get(key), _digits(key)) for _label, key in columns]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main_table(results: Mapping[str, Mapping[str, Mapping]]) -> str:
    """Table 1: SR [%] (higher is better), AT [s] and CR [%] (lower is better) per setting."""
    return _table(results, (("SR [%]", "sr"), ("AT [s]", "at_s"), ("CR [%]", "cr")))


def anchor_table(results: Mapping[str, Mapping[str, Mapping]]) -> str:
    """Table 2: mean tracking error of target [m], spawn [m] and velocity [m/s] per setting."""
    return _table(
        results,
        (
            ("Tgt. [m]", "mte_target_m"),
            ("Spn. [m]", "mte_spawn_m"),
            ("Vel. [m/s]", "mte_velocity_mps"),
        ),
    )


def sr_ci_table(results: Mapping[str, Mapping[str, Mapping]]) -> str:
    """SR with its 95 % Wilson interval and FD (deployment mode) per setting."""
    settings = _settings(results)
    lines = ["| Policy | " + " | ".join(_HEAD.get(s, s) for s in settings) + " |"]
    lines.append("|---|" + "---|" * len(settings))
    for name, row in results.items():
        cells = []
        for s in settings:
            m = row.get(s)
            if not m:
                cells.append("--")
                continue
            lo, hi = m.get("sr_ci", (None, None))
            fd = m.get("fd_m")
            fd_txt = f", FD {fd:.2f} m" if fd is not None else ""
            cells.append(f"{m['sr']:.1f} [{_fmt(lo, 1)}, {_fmt(hi, 1)}]{fd_txt}")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
