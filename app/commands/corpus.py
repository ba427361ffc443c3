"""`headpose corpus export PROJECT --out CORPUS.h5` and `headpose corpus info CORPUS.h5`."""

from __future__ import annotations

import argparse

from app.commands._common import add_force, check_output, emit, emit_json, existing_file, open_project, run_stage

COMMAND = "corpus"
HELP = "export the curated corpus (HDF5) of a project, or summarise one"


def WRITES(args: argparse.Namespace) -> bool:  # noqa: N802 - the CLI's per-module flag
    """`corpus export` writes into the project (exports/) and may checkpoint the journal."""
    return args.corpus_cmd == "export"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="corpus_cmd", required=True)
    e = sub.add_parser("export", help="features, phones, pose, splits and scalers -> one HDF5 file")
    e.add_argument("project", help="project folder")
    e.add_argument("--out", default=None, help="corpus file (default <project>/exports/corpus.h5)")
    e.add_argument("--seed", type=int, default=None, help="split seed (default: project setting, 0)")
    e.add_argument("--preset", choices=("thesis", "greenwood2018"), default=None)
    e.add_argument("--pose-source", choices=("store", "groundtruth"), default=None,
                   help="pose from reconstruction (store) or a demo's ground truth")
    add_force(e)
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    i = sub.add_parser("info", help="counts per split/subject/role, durations, per-axis pose statistics")
    i.add_argument("corpus", type=existing_file, help="corpus.h5")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    c = sub.add_parser("correlate", help="the correlation study of thesis §4.2 (Tables 4.1-4.4): Pearson and "
                       "CCA of features vs rotation, each with a permutation p-value and its chance level")
    c.add_argument("corpus", type=existing_file, help="corpus.h5")
    c.add_argument("--features", default=None, help="comma list (default energy,f0,hofer,busso,logfbank,mfcc); "
                   "also learned:FRONTEND_DIR, text, text-words, text-syntax, text-embedding, A+B")
    c.add_argument("--speakers", default=None, help="speaker sets, e.g. A,B,A+B (default: each subject and all)")
    c.add_argument("--utterances", type=int, default=None, help="N random utterances for the conc CCA (default all)")
    c.add_argument("--seed", type=int, default=0, help="seed of the utterance draw and the permutations")
    c.add_argument("--permutations", type=int, default=100, help="null draws per value (default 100)")
    c.add_argument("--split", choices=("all", "train", "val", "test"), default="all",
                   help="utterances of one split (test: held out from any trained front end)")
    c.add_argument("--role", default="speaker")
    c.add_argument("--out", default=None, help="write an HTML report (tables and plots)")
    add_force(c)
    c.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    return {"export": _export, "info": _info, "correlate": _correlate}[args.corpus_cmd](args)


def _export(args: argparse.Namespace) -> int:
    import os

    from app.jobs.corpus import Settings, corpus_out

    project = open_project(args.project)
    args.out = os.path.abspath(args.out) if args.out else None  # --out: relative to where the command runs
    st = Settings.for_project(project, out=args.out, seed=args.seed, preset=args.preset, pose_source=args.pose_source)
    what = "--out" if args.out else ("[stages.corpus] out" if st.out else "the corpus file")
    out = corpus_out(project, st.out, what)  # --out, the project's setting, or exports/corpus.h5: one rule for all
    st.out = str(check_output(out, [project.store.path, project.root / "project.toml"], force=args.force,
                              what=what))
    res = run_stage("corpus", project, st, quiet=args.quiet or args.json)
    return emit(args, res, _print_export)


def _print_export(r) -> None:
    """The export's one-line summary and its notes (e.g. no 3D pose on a one-camera rig)."""
    print(f"{r.utterances} utterances, {r.frames} frames -> {r.corpus} (splits {r.splits})")
    for note in getattr(r, "notes", []) or []:
        print(f"note: {note}")


def _info(args: argparse.Namespace) -> int:
    from learning.corpus import info

    st = info(args.corpus)
    if args.json:
        emit_json(st)
        return 0
    print(f"corpus   {st['path']}  ({st['utterances']} utterances, {st['frames']} frames, seed {st['seed']})")
    print(f"splits   {st['splits']}")
    for key, g in st["groups"].items():
        rot = "  ".join(f"{a} {v['mean']:+.2f}±{v['std']:.2f}" for a, v in g["pose"].items() if a in
                        ("nod", "yaw", "roll"))
        print(f"  {key:<24} {g['utterances']:4d} utt {g['duration_s']:8.1f} s  {rot}")
    return 0


def _correlate(args: argparse.Namespace) -> int:
    import sys

    from learning.corpus_reader import Corpus
    from learning.correlate import DEFAULT_FEATURES, load_items, study
    from learning.correlate_report import html_report, tables_text

    features = [f.strip() for f in args.features.split(",") if f.strip()] if args.features else list(DEFAULT_FEATURES)
    if args.out:
        check_output(args.out, [args.corpus], force=args.force)
    with Corpus(args.corpus) as c:
        items = load_items(c, features, split=None if args.split == "all" else args.split, role=args.role)
        transcripts = [c.utterances[it.uid].transcript for it in items]
    speakers = [s.strip() for s in args.speakers.split(",")] if args.speakers else None
    rep = study(items, features, speakers=speakers, conc_utterances=args.utterances, permutations=args.permutations,
                seed=args.seed)
    rep.update(corpus=args.corpus, split=args.split, role=args.role)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write(html_report(rep, transcripts))
        rep["report"] = args.out
    if args.json:
        emit_json(rep)
        return 0
    print(tables_text(rep))
    if args.out:
        print(f"report: {args.out}", file=sys.stdout)
    return 0
