"""How soon the style follows a DJ's track change: `python -m models.style_mixes [--split valid]`.

Every ordered pair of songs of different styles in a Tang 2018 split is mixed as a DJ would play
them: the first song's opening (45 s) crossfaded over 1 s into the second, no pause. Each mix is
streamed through the live analysis and the shipped recogniser (`realtime.style.stream`, the show's
own code) twice: as it is, and with `StyleRecogniser.new_song()` (OSC `/choreo/song`) at the
change. Printed per pair, and as medians: seconds after the change until the dominant style is the
second song's for good (within the 30 s judged; inf if not by then). The mixes are written to a
temporary folder only: the songs never leave ../shared.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
import soundfile as sf

from models.data import DataMissing, read_manifest, resolve_data_dir
from realtime.audio import FileSource
from realtime.mel import MelConfig
from realtime.osc.schema import STYLES
from realtime.style.recogniser import StyleRecogniser
from realtime.style.stream import analysed_frames

FPS = 25
FIRST_S = 45.0  # of the first song, its opening
FADE_S = 1.0    # the crossfade
JUDGED_S = 30.0  # of the second song, judged


def write_mix(first: Path, second: Path, out: Path) -> float:
    """The DJ mix of two songs (mono) at `out`; returns the change: the crossfade's middle, in s."""
    a, rate = sf.read(str(first), dtype="float32", always_2d=True)
    b, rate_b = sf.read(str(second), dtype="float32", always_2d=True)
    if rate_b != rate:
        raise ValueError(f"{first.name} and {second.name} differ in sample rate")
    a, b = a.mean(1)[:int(FIRST_S * rate)], b.mean(1)
    fade = int(FADE_S * rate)
    ramp = np.linspace(0.0, 1.0, fade, dtype=np.float32)
    sf.write(str(out), np.concatenate([a[:-fade], a[-fade:] * (1 - ramp) + b[:fade] * ramp, b[fade:]]), rate)
    return (len(a) - fade / 2) / rate


def right_after_change(mix: Path, change_s: float, style: str, cue: bool) -> float:
    """Seconds after `change_s` until the recogniser's dominant style is `style` for good (to
    JUDGED_S after the change; inf if it is not right by then); `cue`: `new_song()` at the change."""
    change = round(change_s * FPS)
    last_wrong = None
    with FileSource(mix, block_size=FileSource.FAST_BLOCK) as source:
        recogniser = StyleRecogniser(MelConfig(source.sample_rate, FPS), STYLES)
        for k, (mel, state) in enumerate(analysed_frames(source, FPS, change_s + JUDGED_S)):
            if cue and k == change:
                recogniser.new_song()
            weights = recogniser.process(mel, state)
            if k >= change and (weights.max() < 0.5 or recogniser.style != style):
                last_wrong = k
    if last_wrong is None:
        return 0.0
    if last_wrong >= change + round(JUDGED_S * FPS) - 1:
        return math.inf
    return (last_wrong + 1) / FPS - change_s


def pair(root: Path, first: str, second: str, style: str, folder: Path) -> dict:
    """One mix, without and with the cue."""
    mix = folder / f"{first}+{second}.wav"
    change = write_mix(root / "audio" / f"{first}.ogg", root / "audio" / f"{second}.ogg", mix)
    result = {"first": first, "second": second,
              "without_cue_s": right_after_change(mix, change, style, cue=False),
              "with_cue_s": right_after_change(mix, change, style, cue=True)}
    mix.unlink()
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", default=None, help="the tang2018 folder (default ../shared/data/tang2018)")
    p.add_argument("--split", default="valid", choices=("train", "valid"))
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = p.parse_args(argv)
    try:
        root = resolve_data_dir(args.data)
    except DataMissing as error:
        print(f"style_mixes: {error}", file=sys.stderr)
        return 2
    songs = [row for row in read_manifest(root) if row["split"] == args.split]
    results = []
    with tempfile.TemporaryDirectory() as folder:
        for a in songs:
            for b in songs:
                if a["style"] != b["style"]:
                    try:
                        results.append(pair(root, a["id"], b["id"], b["style"], Path(folder)))
                    except (OSError, RuntimeError, ValueError) as error:  # a missing, broken or odd song
                        print(f"style_mixes: {a['id']} into {b['id']}: {error}", file=sys.stderr)
                        return 2
                    r = results[-1]
                    print(f"{r['first']:>5} -> {r['second']:<5} right {r['without_cue_s']:5.1f} s after the change, "
                          f"{r['with_cue_s']:5.1f} s with /choreo/song", flush=True)
    summary = {}
    for key in ("without_cue_s", "with_cue_s"):
        values = np.asarray([r[key] for r in results])
        summary[key] = {"median": float(np.median(values)), "within_15_s": int((values <= 15.0).sum())}
    print(f"{len(results)} mixes: median {summary['without_cue_s']['median']:.1f} s without the cue "
          f"({summary['without_cue_s']['within_15_s']} within 15 s), {summary['with_cue_s']['median']:.1f} s "
          f"with it ({summary['with_cue_s']['within_15_s']} within 15 s)")
    if args.json:
        args.json.write_text(json.dumps({"split": args.split, "pairs": results, "summary": summary}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
