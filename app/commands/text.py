"""`headpose text parse "SENTENCE"` (thesis Table 4.6), `headpose text streams CORPUS.h5` (which utterances get
text features, and their widths) and `headpose text vocab CORPUS.h5 --out MAP.png` (t-SNE of the vocabulary,
Figure 4.11)."""

from __future__ import annotations

import argparse

from app.commands._common import add_force, check_output, emit_json, existing_file

COMMAND = "text"
HELP = "text features: parse a sentence (Table 4.6), list a corpus' text streams, map its vocabulary (t-SNE)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="text_cmd", required=True)
    a = sub.add_parser("parse", help="part of speech, fine tag and dependency label of each token")
    a.add_argument("sentence")
    a.add_argument("--json", action="store_true", help="print one JSON object")
    s = sub.add_parser("streams", help="the text streams of every utterance with a transcript")
    s.add_argument("corpus", type=existing_file, help="corpus.h5")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    v = sub.add_parser("vocab", help="2-D t-SNE map of the corpus vocabulary (PNG)")
    v.add_argument("corpus", type=existing_file, help="corpus.h5")
    v.add_argument("--out", required=True, help="output .png")
    v.add_argument("--seed", type=int, default=0)
    add_force(v)
    v.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    return {"parse": _parse, "streams": _streams, "vocab": _vocab}[args.text_cmd](args)


def _parse(args: argparse.Namespace) -> int:
    from learning.features.text import parse

    rows = parse(args.sentence)
    if args.json:
        emit_json({"sentence": args.sentence, "tokens": rows})
        return 0
    print(f"{'':<12} {'PoS':<6} {'Tag':<5} {'Dep':<10} {'PoS (spaCy 3)'}")
    for r in rows:
        print(f"{r['token']:<12} {r['pos_spacy2']:<6} {r['tag']:<5} {r['dep']:<10} {r['pos']}")
    print("PoS: spaCy 2's universal tags, as the thesis printed them (spaCy 3 tags auxiliaries and the copula AUX)")
    return 0


def _streams(args: argparse.Namespace) -> int:
    from learning.corpus_reader import Corpus
    from learning.features.text import parser_note, utterance_text

    rows, note = {}, parser_note()
    with Corpus(args.corpus) as c:
        labels = c.phone_labels()
        for uid, info in sorted(c.utterances.items()):
            if not info.transcript.strip() or not c.has(uid, "phones"):
                rows[uid] = {"transcript": bool(info.transcript.strip()), "streams": {}}
                continue
            parts = utterance_text(info.transcript, c.array(uid, "phones"), labels)
            rows[uid] = {"transcript": True, "frames": info.frames,
                         "words_in_frames": int((parts["text-words"][:, 1] > 0).sum()),
                         "streams": {k: int(v.shape[1]) for k, v in parts.items()}}
    with_text = sum(1 for r in rows.values() if r["streams"])
    out = {"corpus": args.corpus, "utterances": len(rows), "with_text": with_text, "note": note, "rows": rows}
    if args.json:
        emit_json(out)
        return 0
    for uid, r in rows.items():
        what = ", ".join(f"{k} {w}" for k, w in r["streams"].items()) or "no transcript"
        print(f"{uid:<32} {what}")
    print(f"{with_text} of {len(rows)} utterances have text streams")
    if note:
        print(f"note: {note}")
    return 0


def _vocab(args: argparse.Namespace) -> int:
    from learning.corpus_reader import Corpus
    from learning.features.text import vocabulary, vocabulary_map
    from learning.report_plots import vocabulary_png

    check_output(args.out, [args.corpus], force=args.force)
    with Corpus(args.corpus) as c:
        words = vocabulary([i.transcript for i in c.utterances.values()])
    xy = vocabulary_map(words, seed=args.seed)
    with open(args.out, "wb") as fh:
        fh.write(vocabulary_png(words, xy))
    out = {"out": args.out, "words": len(words)}
    if args.json:
        emit_json(out)
    else:
        print(f"{len(words)} words -> {args.out}")
    return 0
