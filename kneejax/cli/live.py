"""``kneejax live``: knee angles from two LSL streams as they come, or a recording played as such streams.

    kneejax live --calibration CAL.npz [--thigh-stream NAME --shank-stream NAME] [--out-stream NAME] [--csv FILE]
    kneejax live [--stand 3 --movement 10] ...        # calibrated from the session's own stand and movement
    kneejax live --replay RECORDING [--speed 1] [--stall thigh:10:2]

Needs ``pylsl`` (``pip install 'kneejax[live]'``); :mod:`kneejax.lsl` does the work.
"""

from __future__ import annotations

import dataclasses

from .. import aot
from ..angles import knee_signs
from ..api import estimate, judge
from ..corrections import name_of
from ..live_calibration import LiveCalibrationOptions, calibrating
from ..outputs import (
    EstimateOptions,
    calibrate_recording,
    check_outputs,
    check_writable,
    file_method,
    method_for,
    named_correction,
)
from ..readers import load_with_options
from ..stream_pairing import calibrated
from .common import CliError, add_reader_arguments, add_result_arguments

#: ``--stall`` streams
STALL_STREAMS = ("thigh", "shank", "both")


def add_command(sub) -> None:
    p = sub.add_parser("live", help="knee angles from two Lab Streaming Layer streams as they come (needs kneejax[live])")
    p.add_argument("--replay", metavar="RECORDING", help="play this recording as the thigh and shank streams instead "
                   "(for demos and tests)")
    p.add_argument("--speed", type=float, default=1.0, help="--replay: times real time (default 1)")
    p.add_argument("--stall", metavar="STREAM:START:LENGTH", help="--replay: leave out LENGTH s of a stream (thigh, shank "
                   "or both) from START s, as a sensor out of radio range")
    p.add_argument("--restart", metavar="STREAM:START:LENGTH", help="--replay: close a stream's outlet at START s and "
                   "open a new one after LENGTH s, as a sensor's app that restarts")
    p.add_argument("--wait", type=float, default=10.0, help="--replay: s to wait for a consumer; without --replay: for "
                   "each stream to appear (default 10)")
    p.add_argument("--thigh-stream", default=None, help="the thigh IMU's stream name (default kneejax-thigh)")
    p.add_argument("--shank-stream", default=None, help="the shank IMU's stream name (default kneejax-shank)")
    p.add_argument("--calibration", help="calibrate from this recording (as kneejax estimate calibrates it: its stand, "
                   "its flexion-only movement or its ordinary movement); without it the session calibrates itself "
                   "from a stand and then ordinary movement (kneejax.live_calibration), the angles flagged "
                   "calibrating until then")
    p.add_argument("--stand", type=float, default=3.0, help="live calibration: s of still stand needed first (default 3)")
    p.add_argument("--movement", type=float, default=10.0, help="live calibration: s of ordinary movement after the "
                   "stand before the first attempt (default 10)")
    p.add_argument("--out-stream", help="LSL stream of the angles: FE, IE, AA (deg) and flags (default kneejax-angles "
                   "where no --csv is given)")
    p.add_argument("--wait-consumer", type=float, default=0.0, help="s to wait for a consumer of --out-stream before the "
                   "inputs are opened (default 0: none)")
    p.add_argument("--csv", help="also write the angles here: t (LSL time, s), fe_deg, ie_deg, aa_deg, flags "
                   "(kneejax.live.FLAGS bits; docs/corrections.md, Live)")
    p.add_argument("--chunk", type=int, default=10, help="samples per estimator call where that many are ready (default 10)")
    p.add_argument("--rate", type=float, help="the grid's rate in Hz (default: the streams' declared rate)")
    p.add_argument("--stall-after", type=float, default=0.5, help="s of silence after which a stream counts as stalled "
                   "and the angles go on without it, flagged (default 0.5)")
    p.add_argument("--duration", type=float, help="stop after this many s")
    p.add_argument("--idle-stop", type=float, help="stop when every stream has been silent this many s")
    add_result_arguments(p)
    add_reader_arguments(p)
    p.set_defaults(func=run_live)


def _lsl():
    try:
        from .. import lsl
    except ImportError as e:  # pylsl, or the liblsl it loads
        raise CliError(f"kneejax live needs pylsl and its liblsl: pip install 'kneejax[live]' ({e})") from None
    return lsl


def _stretch(text: str | None, option: str = "--stall"):
    """``STREAM:START:LENGTH`` of ``--stall`` / ``--restart`` as ``(stream, start s, length s)``."""
    if text is None:
        return None
    parts = text.split(":")
    try:
        stream, start, length = parts[0], float(parts[1]), float(parts[2])
    except (IndexError, ValueError):
        raise CliError(f"{option}: expected STREAM:START:LENGTH (e.g. thigh:10:2), got {text!r}") from None
    if stream not in STALL_STREAMS or len(parts) != 3 or start < 0 or length <= 0:
        raise CliError(f"{option}: expected STREAM:START:LENGTH with STREAM one of {', '.join(STALL_STREAMS)}, "
                       f"START >= 0 and LENGTH > 0, got {text!r}")
    return stream, start, length


def run_live(args) -> int:
    lsl = _lsl()
    names = (args.thigh_stream or lsl.THIGH_STREAM, args.shank_stream or lsl.SHANK_STREAM)
    options = EstimateOptions.from_mapping(vars(args))
    if args.replay:
        stall, restart = _stretch(args.stall), _stretch(args.restart, "--restart")
        session, _ = load_with_options(args.replay, options.reader)
        print(f"kneejax live: replaying {args.replay} as {names[0]}, {names[1]} ({session.n} samples at {session.fs:g} Hz, "
              f"x{args.speed:g})", flush=True)
        pushed = lsl.replay(session, *names, speed=args.speed, stall=stall, restart=restart, wait_s=args.wait)
        print(f"  pushed       {pushed} samples per stream")
        return 0
    if args.chunk < 1:
        raise CliError(f"--chunk must be at least 1, got {args.chunk}")
    if args.csv:
        check_outputs([args.csv], options.inputs)
        check_writable(args.csv)
    if args.calibration:
        with aot.run_once():  # the calibration recording's programs run once in this process
            cal = calibrate_recording(args.calibration, dataclasses.replace(options, calibration=None))
            params, correction = method_for(options)(cal.calibration)
            if not named_correction(options) and correction == "paper":  # kept where its updates agree as a
                params, _ = judge(cal.session, estimate(cal.session, cal.calibration, params), params)  # hinge's there
                correction = name_of(params.correction)
        feeder_for, knee, problems = calibrated(cal.calibration, params), cal.knee, cal.problems
        how = f"calibration {args.calibration}, {correction}"
    else:
        knee, problems, choose = options.knee or "right", [], method_for(options)

        def method(calibration):
            params, _, calibration = file_method(options, calibration, knee, choose)
            return calibration, params

        feeder_for = calibrating(method, LiveCalibrationOptions(stand_s=args.stand, min_movement_s=args.movement),
                                 say=lambda line: print(line, flush=True))
        how = f"calibrated live: a {args.stand:g} s stand, then {args.movement:g} s or more of ordinary movement"
    sinks = []
    if args.out_stream or not args.csv:
        sinks.append(lsl.OutletSink(args.out_stream or lsl.ANGLES_STREAM, args.wait_consumer))
    if args.csv:
        sinks.append(lsl.CsvSink(args.csv))
    print(f"kneejax live: {names[0]} + {names[1]} -> " + ", ".join(
        f"stream {args.out_stream or lsl.ANGLES_STREAM}" if isinstance(s, lsl.OutletSink) else s.path for s in sinks)
        + f" ({how}; {knee} knee)", flush=True)
    try:
        report = lsl.run(feeder_for, *names, sinks, fs=args.rate, chunk=args.chunk, stall_s=args.stall_after,
                         idle_stop_s=args.idle_stop, duration_s=args.duration, resolve_s=args.wait, signs=knee_signs(knee))
    except lsl.LslError as e:
        raise CliError(str(e)) from None
    finally:
        for sink in sinks:
            sink.close()
    print("\n".join(report.lines()))
    for problem in problems:
        print(f"  warning: {problem}")
    return 0
