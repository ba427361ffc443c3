"""`headpose study`: build a randomised real-vs-fake study and score its responses (d′)."""

from __future__ import annotations

import argparse

from app.commands._common import add_force, check_output, emit_json, existing_file, positive_int, unit_interval

COMMAND = "study"
HELP = "real-vs-fake user study: build a randomised clip set, score responses (hit/FA, Z, d')"


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="study_command", metavar="SUBCOMMAND")
    s = sub.add_parser("score", help="score responses: counts, rates, Z scores, d' (equal-variance model)")
    s.add_argument("responses", nargs="?", type=existing_file, help="responses CSV (columns kind, response: real|fake)")
    s.add_argument("--hit-rate", type=unit_interval, help="P('fake' | fake clip), instead of a CSV")
    s.add_argument("--false-alarm-rate", type=unit_interval, help="P('fake' | real clip), instead of a CSV")
    s.add_argument("--n-signal", type=positive_int, help="number of fake trials (for the 0/1-rate correction)")
    s.add_argument("--n-noise", type=positive_int, help="number of real trials (for the 0/1-rate correction)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(_run=run_score)
    b = sub.add_parser("build", help="build a randomised study manifest from real and fake clips")
    b.add_argument("--real", nargs="+", required=True, help="ground-truth animation clips")
    b.add_argument("--fake", nargs="+", required=True, help="predicted animation clips")
    b.add_argument("--out", required=True, help="manifest JSON to write (study.json)")
    b.add_argument("--repeats", type=positive_int, default=1, help="times each clip is shown")
    b.add_argument("--seed", type=int, default=0, help="seed of the presentation order")
    add_force(b)
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(_run=run_build)


def run(args: argparse.Namespace) -> int:
    """Dispatch to the sub-command (argparse sets _run to it)."""
    from geometry.errors import InputError

    raise InputError("give a sub-command", hint="headpose study score ... or headpose study build ...")


def run_score(args: argparse.Namespace) -> int:
    from geometry.errors import InputError
    from learning import study as S

    if args.responses:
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
