"""`headpose align AUDIO TRANSCRIPT --out FILE.TextGrid`: offline forced alignment (pocketsphinx)."""

from __future__ import annotations

import argparse
import sys

from app.commands._common import add_force, check_output, emit_json, existing_file

COMMAND = "align"
HELP = "force-align audio to a transcript (words + stress-marked ARPAbet phones) as a TextGrid"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("audio", type=existing_file, help="WAV/FLAC of one utterance or take")
    p.add_argument("transcript", type=existing_file, help="plain-text transcript (.lab/.txt)")
    p.add_argument("--out", required=True, help="TextGrid to write (words and phones tiers)")
    p.add_argument("--format", choices=("long", "short"), default="long", help="Praat text format")
    add_force(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from capture.outputs import atomic_output
    from learning.features.align import align_file, write_alignment

    args.out = str(check_output(args.out, [args.audio, args.transcript], force=args.force))
    al = align_file(args.audio, args.transcript)
    with atomic_output(args.out) as tmp:
        write_alignment(al, tmp, args.format)
    for w in al.oov:
        print(f"headpose: note: '{w}' is not in the pronouncing dictionary; aligned as "
              f"'{al.substitutions.get(w)}'", file=sys.stderr)
    rep = {"out": args.out, **al.report()}
    if args.json:
        emit_json(rep)
    else:
        print(f"{rep['words']} words, {rep['phones']} phones -> {args.out} ({rep['method']})")
    return 0
