"""`headpose study`: the real-vs-fake listening study: build clips from runs, serve them to raters in a browser,
score the answers (d′ with bootstrap intervals; docs/study.md). The older manifest / CSV forms remain."""

from __future__ import annotations

import argparse

from app.commands._common import (
    add_force,
    bounded,
    check_output,
    emit_json,
    existing_file,
    positive_int,
    unit_interval,
)
from app.jobs.study import MAX_CLIPS, MAX_REPLAYS, MAX_SECONDS

COMMAND = "study"
HELP = "real-vs-fake listening study: build clips from runs, serve them to raters, score d' with intervals"


MAX_REPEATS = 100          # `study build --repeats` (bounded work: 10^6 took 59 s and 2.2 GB)
MAX_BOOTSTRAP = 100_000


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="study_command", metavar="SUBCOMMAND")
    s = sub.add_parser("score", help="score responses: counts, rates, Z scores, d' (equal-variance model)")
    s.add_argument("responses", nargs="?", help="a study folder (from study build/serve) or a responses CSV "
                   "(columns kind, response: real|fake)")
    s.add_argument("--responses", dest="responses_dir", help="responses folder of a served study "
                   "(default STUDY/responses)")
    s.add_argument("--out", help="write an HTML report with the tables and a plot (study folder only)")
    s.add_argument("--bootstrap", type=bounded(int, 0, MAX_BOOTSTRAP), default=2000,
                   help="bootstrap resamples for the confidence intervals (default 2000)")
    s.add_argument("--hit-rate", type=unit_interval, help="P('fake' | fake clip), instead of a CSV")
    s.add_argument("--false-alarm-rate", type=unit_interval, help="P('fake' | real clip), instead of a CSV")
    s.add_argument("--n-signal", type=positive_int, help="number of fake trials (for the 0/1-rate correction)")
    s.add_argument("--n-noise", type=positive_int, help="number of real trials (for the 0/1-rate correction)")
    add_force(s)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(_run=run_score)
    b = sub.add_parser("build", help="render a study folder from a corpus and runs (--corpus, --run), or write a "
                       "randomised manifest of existing clips (--real, --fake)")
    b.add_argument("--corpus", type=existing_file, help="corpus HDF5 holding the utterances and their audio")
    b.add_argument("--run", action="append", dest="runs", help="a trained run folder (repeat for more fake "
                   "conditions)")
    b.add_argument("--split", default="test", choices=["train", "val", "test"], help="corpus split (default test)")
    b.add_argument("--clips", type=bounded(int, 1, MAX_CLIPS), default=6,
                   help="utterances: one real clip and one fake clip per run of each (default 6)")
    b.add_argument("--seconds", type=bounded(float, 0.0, MAX_SECONDS, lo_open=True), default=4.0,
                   help="clip length in seconds (default 4)")
    b.add_argument("--replays", type=bounded(int, 0, MAX_REPLAYS), default=1,
                   help="replays a rater may ask for after the first playing (default 1)")
    b.add_argument("--size", default="360x400", help="clip size WIDTHxHEIGHT in pixels (default 360x400)")
    b.add_argument("--mesh", help=".npz with vertices (M x 3 mm) and optional triangles (default: average face)")
    b.add_argument("--real", nargs="+", help="ground-truth animation clips (manifest only)")
    b.add_argument("--fake", nargs="+", help="predicted animation clips (manifest only)")
    b.add_argument("--out", required=True, help="study folder to create (or manifest JSON with --real/--fake)")
    b.add_argument("--repeats", type=bounded(int, 1, MAX_REPEATS), default=1,
                   help=f"times each clip is shown (--real/--fake; at most {MAX_REPEATS})")
    b.add_argument("--seed", type=int, default=0, help="seed of the utterance choice and presentation order")
    add_force(b)
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(_run=run_build)
    v = sub.add_parser("serve", help="serve a study folder to raters in a browser (prints the URL and admin token)")
    v.add_argument("study", help="study folder from `headpose study build`")
    v.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    v.add_argument("--port", type=bounded(int, 0, 65535), default=8000, help="port (default 8000; 0: any free)")
    v.add_argument("--responses", help="folder for the raters' answer files (default STUDY/responses)")
    v.add_argument("--token", help="admin token (default: a new random one, printed)")
    v.set_defaults(_run=run_serve)


def run(args: argparse.Namespace) -> int:
    """Dispatch to the sub-command (argparse sets _run to it)."""
    from geometry.errors import InputError

    raise InputError("give a sub-command", hint="headpose study score ... or headpose study build ...")


def run_score(args: argparse.Namespace) -> int:
    from pathlib import Path

    from geometry.errors import InputError
    from learning import study as S

    if args.responses and Path(args.responses).is_dir():
        return run_score_study(args)
    if args.responses_dir or args.out:
        raise InputError("--responses and --out score a study folder", hint="headpose study score STUDY/")
    if args.responses:
        if not Path(args.responses).is_file():
            raise InputError("no such responses file or study folder", path=args.responses,
                             hint="give a study folder or a responses CSV")
        out = S.score_counts(S.count_responses(S.read_responses(args.responses)))
        rates = out["rates"]
    elif args.hit_rate is not None and args.false_alarm_rate is not None:
        out = S.d_prime_from_rates(args.hit_rate, args.false_alarm_rate, args.n_signal, args.n_noise)
        rates = {"hit": out["hit_rate"], "miss": 1 - out["hit_rate"], "false_alarm": out["false_alarm_rate"],
                 "correct_reject": 1 - out["false_alarm_rate"]}
        out["preference"] = S.preference(rates)
        out["rates"] = rates
    else:
        raise InputError("nothing to score", hint="give RESPONSES.csv or --hit-rate H --false-alarm-rate F")
    out["preference_table"] = S.preference_table(rates)
    if args.json:
        emit_json(out)
        return 0
    if "counts" in out:
        c = out["counts"]
        print(f"hits {c['hits']}  misses {c['misses']}  false alarms {c['false_alarms']}  "
              f"correct rejects {c['correct_rejects']}")
    print(f"hit rate {out['hit_rate']:.3f}  false-alarm rate {out['false_alarm_rate']:.3f}  "
          f"(correction: {out['correction']})")
    print(f"d' {out['d_prime']:.3f}  Z(hit) {out['z_hit']:.3f}  Z(FA) {out['z_false_alarm']:.3f}  [{out['model']}]")
    pr = out["preference"]
    print(f"normalised preference: truth {pr['truth']:.2f}  prediction {pr['prediction']:.2f}")
    return 0


def run_build(args: argparse.Namespace) -> int:
    from pathlib import Path

    from geometry.errors import InputError
    from learning import study as S

    if args.corpus or args.runs:
        return run_build_folder(args)
    if not args.real or not args.fake:
        raise InputError("nothing to build",
                         hint="give --corpus C.h5 --run RUN (render clips) or --real ... --fake ...")

    for p in list(args.real) + list(args.fake):
        if not Path(p).is_file():
            raise InputError("clip not found", path=p, hint="render clips with the review panel or headpose report")
    out = check_output(args.out, [*args.real, *args.fake], force=args.force)
    base = out.parent.resolve()
    rel = [str(Path(p).resolve().relative_to(base)) if Path(p).resolve().is_relative_to(base)
           else str(Path(p).resolve()) for p in args.real]
    relf = [str(Path(p).resolve().relative_to(base)) if Path(p).resolve().is_relative_to(base)
            else str(Path(p).resolve()) for p in args.fake]
    trials = S.build_study(rel, relf, seed=args.seed, repeats=args.repeats)
    S.save_study(out, trials, seed=args.seed, note="paths relative to this file where possible")
    if args.json:
        emit_json({"manifest": str(out), "trials": len(trials), "seed": args.seed})
    else:
        print(f"{len(trials)} trials written to {out}")
    return 0


def _size(text: str) -> tuple[int, int]:
    """WIDTHxHEIGHT in pixels, 32..1920 each."""
    from geometry.errors import InputError

    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--size {text!r} is not WIDTHxHEIGHT", hint="e.g. --size 360x400") from None
    if not (32 <= w <= 1920 and 32 <= h <= 1920):
        raise InputError(f"--size {text} is outside 32..1920 pixels a side", hint="e.g. --size 360x400")
    return w, h


def run_build_folder(args: argparse.Namespace) -> int:
    """`study build --corpus C.h5 --run RUN ...`: render the clips and write the study folder."""
    from app.commands._common import run_job
    from app.jobs import study as J
    from geometry.errors import InputError

    if not args.corpus or not args.runs:
        raise InputError("a rendered study needs --corpus and at least one --run",
                         hint="headpose study build --corpus C.h5 --run RUN --out STUDY/")
    if args.real or args.fake:
        raise InputError("--real/--fake list existing clips; --corpus/--run render new ones: give one or the other")
    settings = J.Settings(corpus=args.corpus, runs=args.runs, out=args.out, split=args.split, clips=args.clips,
                          seconds=args.seconds, seed=args.seed, replays=args.replays, size=_size(args.size),
                          mesh=args.mesh)
    res = run_job(J.build, settings, quiet=args.json)
    if args.json:
        emit_json(res.to_json())
    else:
        per = ", ".join(f"{n} {c}" for c, n in res.conditions.items())
        print(f"study written to {res.folder}: {per} clips of {res.seconds:g} s; serve it with "
              f"`headpose study serve {res.folder}`")
    return 0


def run_serve(args: argparse.Namespace) -> int:
    """`study serve STUDY/`: the rater page and the admin page until Ctrl+C."""
    from app.study.server import Study, serve
    from geometry.errors import InputError

    if args.token is not None and len(args.token) < 16:
        raise InputError("--token is shorter than 16 characters", hint="leave it out for a random one")
    study = Study(args.study, args.responses, args.token)

    def ready(addrs: list) -> None:
        host = args.host if ":" not in args.host else f"[{args.host}]"
        port = addrs[0][1]
        print(f"rater page: http://{host}:{port}/", flush=True)
        print(f"admin page: http://{host}:{port}/admin?token={study.token}", flush=True)
        print(f"answers go to {study.store.folder}; stop with Ctrl+C", flush=True)
        if args.host not in ("127.0.0.1", "localhost", "::1"):
            print(f"note: {args.host} is reachable from the network; for an online study put a TLS reverse "
                  "proxy in front (docs/study.md)", flush=True)

    serve(study, args.host, args.port, ready)
    print(f"stopped; answers are in {study.store.folder}", flush=True)
    return 0


def run_score_study(args: argparse.Namespace) -> int:
    """`study score STUDY/`: per fake condition d' with intervals, per rater, Table 6.11 layout, report."""
    from pathlib import Path

    from app.jobs.study import load_manifest
    from app.study import report
    from app.study.responses import read_all, trials
    from geometry.errors import InputError
    from learning.study_score import score_study

    manifest = load_manifest(args.responses)
    folder = Path(args.responses_dir) if args.responses_dir else Path(args.responses) / "responses"
    if args.responses_dir and not folder.is_dir():
        raise InputError("no such responses folder", path=str(folder), hint="give the folder `study serve` wrote")
    answers = read_all(folder)
    t = trials(manifest, answers)
    if not t:
        raise InputError("no answers to score yet", path=str(folder), hint="serve the study and collect answers")
    out = score_study(t, manifest["conditions"], len(manifest["clips"]), n_boot=args.bootstrap,
                      seed=int(manifest.get("seed", 0)))
    out["study"] = str(args.responses)
    out["responses"] = str(folder)
    if args.out:
        target = check_output(args.out, [folder / f"{r}.jsonl" for r in answers], force=args.force)
        report.write_html(target, out)
        out["report"] = str(target)
    if args.json:
        from learning.evaluate import json_safe

        emit_json(json_safe(out))
        return 0
    print("\n".join(report.text_tables(out)))
    if args.out:
        print(f"report written to {out['report']}")
    return 0
