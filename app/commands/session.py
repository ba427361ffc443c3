"""`headpose session PROJECT --script SCRIPT.csv|.toml --take T --camera CAM=DEVICE ... --audio S=DEVICE ...`.

The terminal prompter: each line is shown with its speaker and style; Enter moves on, `r` retakes, `s`
skips, `q` stops. `headpose gui PROJECT` has the same session on its Capture page, with a full-screen
prompter. `--no-devices` logs the prompt times against the wall clock (plus --timecode-offset-s) for a
take filmed elsewhere; `--from-log LOG --take T` later cuts that imported take's utterances from the log.
"""

from __future__ import annotations

import argparse

from app.commands._common import emit, existing_file, finite_float, open_project, run_job
from geometry.errors import InputError

COMMAND = "session"
HELP = "run a scripted recording session: prompter lines become the take's utterances"


def WRITES(args: argparse.Namespace) -> bool:  # noqa: N802 - the CLI's per-module flag
    """The recording holds the lock itself; a no-device session and --from-log write under the CLI's lock."""
    return bool(args.no_devices or args.from_log)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", help="project folder")
    p.add_argument("--script", type=existing_file, help="the script: .csv (vignette,speaker,text,style) or .toml")
    p.add_argument("--take", required=True, help="take name, e.g. T01")
    p.add_argument("--camera", action="append", default=[], metavar="CAM=DEVICE", help="as `headpose record`")
    p.add_argument("--audio", action="append", default=[], metavar="SUBJECT=DEVICE", help="as `headpose record`")
    p.add_argument("--codec", choices=("h264", "ffv1", "mjpeg", "rawvideo"), help="as `headpose record`")
    p.add_argument("--no-devices", action="store_true", help="record nothing; log prompt times by the wall clock")
    p.add_argument("--timecode-offset-s", type=finite_float, default=0.0,
                   help="seconds to add to the wall clock to match the recorders' timecode (--no-devices)")
    p.add_argument("--ltc", metavar="DEVICE", default="",
                   help="an audio input carrying the recorders' LTC (alsa:hw:1, file:ltc.wav), with --no-devices")
    p.add_argument("--from-log", type=existing_file,
                   help="a --no-devices prompt log: cut the imported take's utterances")
    p.add_argument("--replace", action="store_true", help="record the take again / replace its log")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    from app.commands.import_take import parse_pairs

    project = open_project(args.project)
    if args.from_log:
        from app.jobs.session import rows_from_timecode_log
        from capture.utterance_import import import_rows

        cut = rows_from_timecode_log(project, args.from_log, args.take)
        if not cut:
            raise InputError("the prompt log holds no line that was read", path=args.from_log,
                             hint="give the log a --no-devices session wrote (media/sessions/TAKE.prompts.jsonl)")
        rows = import_rows(project, cut, replace=args.replace)
        return emit(args, {"take": args.take, "utterances": len(rows)},
                    lambda r: print(f"{r['utterances']} utterances cut from {args.from_log} into {args.take}"))
    if not args.script:
        raise InputError("give --script SCRIPT.csv|.toml (or --from-log LOG)")
    from app.jobs.session import Settings, run as session  # noqa: I001

    st = Settings.for_project(project, script=args.script, take=args.take,
                              cameras=parse_pairs(args.camera, "camera"), audio=parse_pairs(args.audio, "audio"),
                              codec=args.codec, no_devices=args.no_devices or None,
                              timecode_offset_s=args.timecode_offset_s, ltc=args.ltc or None,
                              replace=args.replace or None)
    if not st.no_devices and not st.cameras and not st.audio:
        raise InputError("give --camera / --audio devices, or --no-devices for external recorders")
    return emit(args, run_job(session, project, st, quiet=True), _print)


def _print(res) -> None:
    """Lines read and skipped, utterances written, where the log is."""
    print(f"session {res.take}: {res.lines_read} lines read, {res.lines_skipped} skipped, "
          f"{res.utterances} utterances written; prompt log {res.log}")
