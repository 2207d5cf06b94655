"""Check a game's RAM position bytes against the agent's sprite on the screen, and fit the mapping.

This is how the tables in ``partaware.envs.ram_positions`` were checked (its module docstring holds
the numbers). ALE runs with frame skip 1 and no sticky actions; an agent presses random actions
(each held for a random 1..``--hold`` frames). After every frame the RAM and the RGB screen
(``ALEInterface.getScreenRGB()``) are read, the sprite is located by its exact palette colours
(``ram_positions.sprite_box``, the same measurement ``find_sprite`` and the tests use) and its
bounding-box centre, in native 210x160 pixels, is compared with the RAM bytes read ``lag`` frames
earlier, for every lag up to ``--max-lag``. For each lag a line ``centre = scale * byte + offset``
is fitted per axis (robustly: see ``_fit``), then rounded (see ``_round``), and its agreement is
reported: the share of frames where the centre is exact, within 1 and 2 px, and the largest error,
with the byte values of the frames more than 1 px off (where the exceptions are), for all frames
and for those more than ``--death-window`` frames from a lost life. The table's own mapping, where
the game has one, is reported too.

``--explore`` replaces the plain random agent by a small Go-Explore-like search: it keeps the
emulator state of the first visit to every cell (room, x // 8, y // 8 of the RAM bytes) where the
sprite was seen at rest (x and y unchanged for three frames: not in the middle of a jump or a
fall), and starts each segment of ``--segment`` random frames from a rarely visited cell, which
covers much more of a screen than random play that keeps dying. (The MontezumaRevenge and Hero
records in ``ram_positions`` came from a search of this kind made before this tool existed; the
Qbert record from this one.)

Examples::

    python tools/calibrate_ram_positions.py --game Qbert --frames 20000 --explore
    python tools/calibrate_ram_positions.py --game Seaquest --frames 3000
    # a game without a table entry: name the bytes (here AtariARI's Pong player_x, player_y), the
    # sprite's colours and the playfield rows
    python tools/calibrate_ram_positions.py --game Pong --x-addr 46 --y-addr 51 --colour 92,186,92 --rows 34,194
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

import numpy as np

from partaware.envs.ram_positions import RAM_LAYOUTS, RamLayout, sprite_box
from partaware.games import resolve_game


def _triple(text: str) -> tuple[int, int, int]:
    parts = tuple(int(v) for v in text.split(","))
    if len(parts) != 3 or not all(0 <= v <= 255 for v in parts):
        raise argparse.ArgumentTypeError(f"a colour is R,G,B with values 0..255, got {text!r}")
    return parts  # type: ignore[return-value]


def _pair(text: str) -> tuple[int, int]:
    parts = tuple(int(v) for v in text.split(","))
    if len(parts) != 2 or not 0 <= parts[0] < parts[1] <= 210:
        raise argparse.ArgumentTypeError(f"rows are LO,HI with 0 <= LO < HI <= 210, got {text!r}")
    return parts  # type: ignore[return-value]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--game", required=True, help="any name partaware accepts (Qbert, ALE/Zaxxon-v5, hero)")
    p.add_argument("--frames", type=int, default=5000, help="emulator frames to measure (default 5000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hold", type=int, default=8, help="an action is held for 1..HOLD frames (default 8)")
    p.add_argument("--max-lag", type=int, default=2, help="lags (frames) between RAM and screen to try")
    p.add_argument("--explore", action="store_true", help="Go-Explore-like restarts from rarely seen cells")
    p.add_argument("--segment", type=int, default=120, help="frames per exploration segment (default 120)")
    p.add_argument(
        "--death-window",
        type=int,
        default=90,
        help="also report the agreement without the frames this close to a lost life (default 90)",
    )
    p.add_argument("--x-addr", type=int, help="RAM byte of x (default: the table's)")
    p.add_argument("--y-addr", type=int, help="RAM byte of y (default: the table's)")
    p.add_argument("--room-addr", type=int, help="RAM byte of the room, for --explore's cells")
    p.add_argument("--colour", type=_triple, action="append", help="sprite colour R,G,B (repeatable)")
    p.add_argument("--rows", type=_pair, help="native playfield rows LO,HI to search the sprite in")
    p.add_argument("--min-blob", type=int, help="use the largest colour blob with at least this many pixels")
    p.add_argument("--json", help="also write the results to this JSON file")
    return p


def layout_from_args(args: argparse.Namespace) -> tuple[RamLayout, RamLayout | None]:
    """The layout to measure with (the table's, with any overrides) and the table's own (or None)."""
    rom = resolve_game(args.game)
    table = RAM_LAYOUTS.get(rom)
    if table is None:
        missing = [n for n in ("x_addr", "y_addr", "colour", "rows") if getattr(args, n) is None]
        if missing:
            flags = ", ".join("--" + n.replace("_", "-") for n in missing)
            sys.exit(f"calibrate: {rom!r} has no RAM table entry: give {flags}")
        base = RamLayout(rom, args.x_addr, args.y_addr, None, 1.0, 0.0, 1.0, 0.0, 0, (), (0, 210), "command line")
    else:
        base = table
    over = {
        k: v
        for k, v in dict(
            x_addr=args.x_addr,
            y_addr=args.y_addr,
            room_addr=args.room_addr,
            sprite_colours=tuple(args.colour) if args.colour else None,
            play_rows=args.rows,
            min_blob_pixels=args.min_blob,
        ).items()
        if v is not None
    }
    return dataclasses.replace(base, **over), table


def collect(layout: RamLayout, args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run the agent; returns boxes float (N, 4) (NaN where not found), RAMs uint8 (L+1, N, 128),
    where ``rams[L, t]`` is the RAM read ``L`` frames before frame ``t``'s screen (the frame is left
    out where that crosses a reset or a restart), and ``dying`` bool (N,): a life is lost (or the
    game ends) within ``--death-window`` frames before or after frame ``t``, without a restart in
    between."""
    import ale_py
    from ale_py import roms

    ale_py.ALEInterface.setLoggerMode(ale_py.LoggerMode.Error)
    ale = ale_py.ALEInterface()
    ale.setInt("random_seed", args.seed)
    ale.setFloat("repeat_action_probability", 0.0)
    ale.setInt("frame_skip", 1)
    ale.loadROM(roms.get_rom_path(layout.rom))
    actions = ale.getMinimalActionSet()
    rng = np.random.default_rng(args.seed)
    n, lags = args.frames, args.max_lag
    boxes = np.full((n, 4), np.nan)
    rams = np.zeros((lags + 1, n, 128), dtype=np.uint8)
    valid = np.zeros((lags + 1, n), dtype=bool)
    history: list[np.ndarray] = [ale.getRAM().copy()]  # RAMs since the last reset or restart
    run = np.zeros(n, dtype=np.int64)  # which stretch of uninterrupted play frame t belongs to
    lost = np.zeros(n, dtype=bool)  # a life was lost (or the game ended) on frame t
    run_id, lives = 0, ale.lives()
    archive: dict[tuple[int, int, int], list] = {}  # cell -> [state, visits]
    action, held, seg = 0, 0, 0
    for t in range(n):
        if args.explore and seg >= args.segment and archive:
            cells = list(archive)
            weights = np.array([1.0 / np.sqrt(1 + archive[c][1]) for c in cells])
            cell = cells[rng.choice(len(cells), p=weights / weights.sum())]
            archive[cell][1] += 1
            ale.restoreState(archive[cell][0])
            history, seg, run_id, lives = [ale.getRAM().copy()], 0, run_id + 1, ale.lives()
        if held <= 0:
            action, held = int(rng.integers(len(actions))), int(rng.integers(1, args.hold + 1))
        ale.act(actions[action])
        held -= 1
        seg += 1
        ram = ale.getRAM().copy()
        history.append(ram)
        run[t], lost[t], lives = run_id, ale.lives() < lives or ale.game_over(), ale.lives()
        box = sprite_box(layout, ale.getScreenRGB())
        if box is not None:
            boxes[t] = box
        for lag in range(lags + 1):
            if lag < len(history) - 1:
                rams[lag, t], valid[lag, t] = history[-1 - lag], True
        xy = [(int(h[layout.x_addr]), int(h[layout.y_addr])) for h in history[-3:]]
        if args.explore and box is not None and len(set(xy)) == 1 and len(xy) == 3:
            # the agent is seen and at rest (not in the middle of a jump or a fall that may kill it)
            room = 0 if layout.room_addr is None else int(ram[layout.room_addr])
            cell = (room, xy[0][0] // 8, xy[0][1] // 8)
            if cell not in archive:
                archive[cell] = [ale.cloneState(), 0]
        if ale.game_over():
            ale.reset_game()
            history, seg = [ale.getRAM().copy()], args.segment  # restart from the archive, if exploring
            run_id, lives = run_id + 1, ale.lives()
        del history[: -(lags + 2)]
    boxes[~valid.all(0)] = np.nan  # compare every lag on the same frames
    dying = np.zeros(n, dtype=bool)
    for e in np.flatnonzero(lost):  # before (an explosion) or after (Qbert's fall) the counter drops
        lo, hi = max(0, e - args.death_window), e + args.death_window + 1
        dying[lo:hi] |= run[lo:hi] == run[e]
    return boxes, rams, dying


def _fit(byte: np.ndarray, centre: np.ndarray) -> tuple[float, float]:
    """A line ``centre = a * byte + b`` through the median centre of each byte value seen, robust
    to values where the sprite is half hidden or something else with its colour enlarged the box,
    and not pulled by a value the agent sat at for many frames: the scale in [-2, 2] (steps of
    1/64) whose median offset puts the most byte values within 1 px, then least squares on those."""
    values = np.unique(byte)
    med = np.array([np.median(centre[byte == v]) for v in values])
    values = values.astype(float)
    if len(values) < 2:  # the byte never changed: no scale can be measured
        return 1.0, float(med[0] - values[0])
    best = (-1, 1.0, 0.0)
    for a in [s / 64 for s in range(-128, 129) if s]:
        b = float(np.median(med - a * values))
        hits = int(np.sum(np.abs(a * values + b - med) <= 1.0))
        if hits > best[0]:
            best = (hits, a, b)
    _, a, b = best
    keep = np.abs(a * values + b - med) <= 1.0
    if keep.sum() >= 2:
        a, b = np.polyfit(values[keep], med[keep], 1)
    return float(a), float(b)


def _round(scale: float, byte: np.ndarray, centre: np.ndarray) -> tuple[float, float]:
    """The fitted scale rounded to a multiple of 1/4 where that moves no frame by more than 1/2 px
    over the bytes seen (else to 1/100), and the offset for it: the median over the frames within
    1 px of the line, rounded to 1/2 px."""
    byte = byte.astype(float)
    quarter = round(scale * 4) / 4
    a = quarter if abs(quarter - scale) * float(np.ptp(byte)) <= 0.5 else round(scale, 2)
    b = float(np.median(centre - a * byte))
    near = np.abs(a * byte + b - centre) <= 1.0
    if near.any():
        b = float(np.median(centre[near] - a * byte[near]))
    return a, round(b * 2) / 2


def agreement(err: np.ndarray, byte: np.ndarray) -> dict:
    """Exact / within-1-px / within-2-px shares and the largest error of one axis (native px)."""
    err = np.abs(err)
    off = err > 1.0
    return dict(
        exact=float(np.mean(err < 1e-9)),
        within_1px=float(np.mean(~off)),
        within_2px=float(np.mean(err <= 2.0)),
        max_error_px=float(err.max()),
        byte_range_of_errors_over_1px=[int(byte[off].min()), int(byte[off].max())] if off.any() else None,
    )


def analyse(layout: RamLayout, table: RamLayout | None, boxes: np.ndarray, rams: np.ndarray, dying: np.ndarray) -> dict:
    found = ~np.isnan(boxes[:, 0])
    b = boxes[found]
    alive = ~dying[found]
    row_c, col_c = (b[:, 0] + b[:, 1] + 1) / 2, (b[:, 2] + b[:, 3] + 1) / 2
    out: dict = dict(
        game=layout.rom,
        frames=int(len(boxes)),
        frames_with_sprite=int(found.sum()),
        frames_with_sprite_not_dying=int(alive.sum()),
        x_addr=layout.x_addr,
        y_addr=layout.y_addr,
        colours=[list(c) for c in layout.sprite_colours],
        play_rows=list(layout.play_rows),
        min_blob_pixels=layout.min_blob_pixels,
        sprite_height_px=dict(zip(*(v.tolist() for v in np.unique(b[:, 1] - b[:, 0] + 1, return_counts=True)))),
        sprite_width_px=dict(zip(*(v.tolist() for v in np.unique(b[:, 3] - b[:, 2] + 1, return_counts=True)))),
        lags={},
    )
    if not found.any():
        return out
    for lag in range(rams.shape[0]):
        x, y = rams[lag][found, layout.x_addr], rams[lag][found, layout.y_addr]
        fit_on = alive if alive.sum() >= 100 else np.ones_like(alive)  # a dying sprite need not follow the RAM
        xa, xb = _fit(x[fit_on], col_c[fit_on])
        ya, yb = _fit(y[fit_on], row_c[fit_on])
        r = dict(
            x_range=[int(x.min()), int(x.max())],
            y_range=[int(y.min()), int(y.max())],
            x_range_not_dying=[int(x[alive].min()), int(x[alive].max())] if alive.any() else None,
            y_range_not_dying=[int(y[alive].min()), int(y[alive].max())] if alive.any() else None,
            fit=dict(x_scale=xa, x_offset=xb, y_scale=ya, y_offset=yb),
        )
        (rxa, rxb), (rya, ryb) = _round(xa, x[fit_on], col_c[fit_on]), _round(ya, y[fit_on], row_c[fit_on])
        models = {"rounded": dict(x_scale=rxa, x_offset=rxb, y_scale=rya, y_offset=ryb)}
        if table is not None:
            models["table"] = dict(
                x_scale=table.x_scale, x_offset=table.x_offset, y_scale=table.y_scale, y_offset=table.y_offset
            )
        for name, m in models.items():
            ex = m["x_scale"] * x + m["x_offset"] - col_c
            ey = m["y_scale"] * y + m["y_offset"] - row_c
            r[name] = dict(model=m)
            for part, sel in (("all", np.ones_like(alive)), ("not_dying", alive)):
                if not sel.any():
                    continue
                r[name][part] = dict(
                    frames=int(sel.sum()),
                    x=agreement(ex[sel], x[sel]),
                    y=agreement(ey[sel], y[sel]),
                    both_within_1px=float(np.mean((np.abs(ex[sel]) <= 1) & (np.abs(ey[sel]) <= 1))),
                )
        out["lags"][lag] = r
    return out


def _line(a: dict) -> str:
    x, y = a["x"], a["y"]
    return (
        f"{a['frames']} frames: x exact {x['exact']:.1%}, <=1px {x['within_1px']:.1%}, <=2px {x['within_2px']:.1%},"
        f" max {x['max_error_px']:g} (>1px at bytes {x['byte_range_of_errors_over_1px']}); y exact {y['exact']:.1%},"
        f" <=1px {y['within_1px']:.1%}, <=2px {y['within_2px']:.1%}, max {y['max_error_px']:g} (>1px at bytes "
        f"{y['byte_range_of_errors_over_1px']}); both <=1px {a['both_within_1px']:.1%}"
    )


def report(res: dict, table: RamLayout | None) -> str:
    lines = [
        f"{res['game']}: {res['frames']} frames, sprite found on {res['frames_with_sprite']} "
        f"({res['frames_with_sprite_not_dying']} not within --death-window frames of a lost life); "
        f"x byte {res['x_addr']}, "
        f"y byte {res['y_addr']}, colours {res['colours']}, rows {res['play_rows']}, "
        f"min blob {res['min_blob_pixels']}",
        f"  sprite heights {res['sprite_height_px']}",
        f"  sprite widths  {res['sprite_width_px']}",
    ]
    for lag, r in res["lags"].items():
        f = r["fit"]
        lines.append(
            f"  lag {lag}: x {r['x_range']}, y {r['y_range']} (not dying: x {r['x_range_not_dying']}, "
            f"y {r['y_range_not_dying']}); fit col = {f['x_scale']:.3f} x + {f['x_offset']:.2f},"
            f" row = {f['y_scale']:.3f} y + {f['y_offset']:.2f}"
        )
        for name in ("rounded", "table"):
            if name not in r:
                continue
            m = r[name]["model"]
            lines.append(
                f"    {name} col = {m['x_scale']:g} x + {m['x_offset']:g}, row = {m['y_scale']:g} y + {m['y_offset']:g}"
            )
            for part in ("all", "not_dying"):
                if part in r[name]:
                    lines.append(f"      {part:9s} {_line(r[name][part])}")
    if table is not None:
        lines.append(f"  the table uses lag {table.lag_frames}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if min(args.frames, args.hold, args.segment, args.death_window) < 1 or args.max_lag < 0:
        sys.exit("calibrate: --frames, --hold, --segment and --death-window must be >= 1, --max-lag >= 0")
    layout, table = layout_from_args(args)
    boxes, rams, dying = collect(layout, args)
    res = analyse(layout, table, boxes, rams, dying)
    print(report(res, table))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
