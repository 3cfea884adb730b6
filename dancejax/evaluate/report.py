"""The results as one aligned plain-text table, and as strict JSON."""

from __future__ import annotations

import math
from typing import Any

import numpy as np



# ----------------------------------------------------------------------------------------
# The table

COLUMNS = ("genre", "dance", "acc", "FID_k", "Div_k", "speed", "jerk", "flips", "frozen",
           "novelty", "BA", "BA-gain", "travel", "skate", "air", "reach", "weight", "time",
           "space", "flow")
EFFORT_KEYS = ("weight_ratio", "time_ratio", "space_ratio", "flow_ratio")


def _num(x: Any, fmt: str = ".2f") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, fmt)


def _spread(s: dict, fmt: str) -> str:
    if not all(isinstance(s[k], float) and math.isfinite(s[k]) for k in ("median", "min", "max")):
        return "-"
    return f"{format(s['median'], fmt)} ({format(s['min'], fmt)}-{format(s['max'], fmt)})"


def _frozen_cell(row: dict) -> str:
    """``frozen/windows``, then ``(n in music)`` where some frozen windows are silent."""
    cell = f"{row['frozen']}/{row['frozen_windows']}"
    in_music = row.get("frozen_in_music")
    if in_music is not None and in_music != row["frozen"]:
        cell += f" ({in_music} in music)"
    return cell


def table_rows(results: dict[str, Any]) -> list[list[str]]:
    """The table as rows of cells (the header first)."""
    out = [list(COLUMNS)]
    epoch = results.get("epoch")
    for g, res in results["genres"].items():
        for key, row in res["rows"].items():
            label = {"model": "model" + (f" (epoch {epoch})" if epoch is not None else ""),
                     "other songs": f"model, asked {g}, other genres' songs",
                     "heard": "model, no genre asked (heard)",
                     "no beat sync": "model, no beat sync (as generated)",
                     "replica": "replica (plain MSE)", "mean pose": "mean pose"}.get(key, key)
            if isinstance(row, str):
                out.append([g, label, row] + [""] * (len(COLUMNS) - 3))
                continue
            if key == "real clip":
                label = f"real clip {row['clip']}"
            elif key == "other genre":
                label = f"real {row['genre']} clip {row['clip']}"
            flips = str(row["hip_flips"])
            if row["hip_flips_raw"] != row["hip_flips"]:
                flips += f" (raw {row['hip_flips_raw']})"
            out.append([g, label, _num(row["genre_accuracy"]), _num(row["fid_k"], ".1f"),
                        _num(row["div_k"]), _num(row["speed_ratio"]), _num(row["jerk_ratio"]),
                        flips, _frozen_cell(row),
                        _num(row["novelty"]), _num(row["beat_align"]),
                        _num(row.get("beat_align_gain"), "+.2f"),
                        _num(row.get("travel_ratio")), _num(row.get("skating_ratio")),
                        _num(row.get("airborne"), ".1%"), _num(row.get("max_distance"), ".0f")]
                       + [_num(row.get(k)) for k in EFFORT_KEYS])
        y = res["real clips"]
        out.append([g, f"real clips ({y['clips']}): median (range)",
                    _num(y["genre_accuracy_loto"]) + " loto", _spread(y["fid_k"], ".1f"),
                    _num(y["div_k"]), _spread(y["speed_ratio"], ".2f"),
                    _spread(y["jerk_ratio"], ".2f"), str(y["hip_flips"]), str(y["frozen"]),
                    "", "", "", _spread(y["travel_ratio"], ".2f") if "travel_ratio" in y else "",
                    _spread(y["skating_ratio"], ".2f") if "skating_ratio" in y else "", "", ""]
                   + [""] * len(EFFORT_KEYS))
    return out


def summary_lines(results: dict[str, Any]) -> list[str]:
    """The figures beside the table: how much the asked genre changes the dance, and how
    well the model's music-genre recognizer hears genres."""
    lines = []
    effect = {g: r.get("genre_effect_deg") for g, r in results["genres"].items()}
    if any(v is not None for v in effect.values()):
        lines.append("genre effect (mean angle per joint between the genres' dances to the "
                     "same song): " + ", ".join(f"{g} songs {_num(v, '.1f')}°"
                                                 for g, v in effect.items()))
    synced = {g: r["rows"]["model"].get("beat_sync") for g, r in results["genres"].items()
              if isinstance(r["rows"].get("model"), dict)}
    if any(synced.values()):
        lines.append("beat sync (the model's dances re-timed onto their songs' beats): "
                     + ", ".join(f"{g} {s['matched']} of {s['music_beats']} beats matched "
                                 f"(+{s['matched_half']} half beats), speed-up "
                                 f"{s['min_speedup']:.2f}-{s['max_speedup']:.2f}"
                                 for g, s in synced.items() if s))
    rec = results.get("recognizer")
    if rec:
        lines.append(f"music-genre recognizer, leave-one-song-out per 10-s window "
                     f"({rec['songs']} songs, {rec['augment']} augmented copies each): "
                     + ", ".join(f"{g} {_num(v)} ({rec['windows'][g]} windows)"
                                 for g, v in rec["per_genre"].items()))
    elif "recognizer" in results:
        lines.append("music-genre recognizer: none in this model")
    return lines


def format_table(results: dict[str, Any]) -> str:
    """One aligned plain-text table (first two columns left-aligned, the rest right)."""
    rows = table_rows(results)
    widths = [max(len(r[i]) for r in rows) for i in range(len(COLUMNS))]
    lines = []
    for n, r in enumerate(rows):
        cells = [c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))]
        lines.append("  ".join(cells).rstrip())
        if n == 0:
            lines.append("-" * len(lines[0]))
    return "\n".join(lines + summary_lines(results))


# ----------------------------------------------------------------------------------------
# Command line


def json_ready(x: Any) -> Any:
    """``x`` with NumPy scalars as Python numbers and NaN/inf as None (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): json_ready(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_ready(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
