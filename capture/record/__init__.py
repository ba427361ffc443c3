"""Live capture: cameras and microphones opened through FFmpeg (PyAV), each written to disk as it arrives.

devices.py names and opens devices (`v4l2:/dev/video0`, `alsa:hw:1`, `lavfi:testsrc2=...`, ...); sinks.py
writes Matroska video, kill-safe WAV and the per-frame capture timestamps; worker.py is one stream's
process; slots.py the non-blocking latest-frame and level slots the previews read; recorder.py runs a
take's streams on one clock; take.py turns a finished recording into an ordinary take; script.py reads a
session script and turns its prompt log into utterances. docs/capture.md describes the whole.
"""
