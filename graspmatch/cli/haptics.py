"""``graspmatch haptics``: success prediction from tactile and kinesthetic readings.

    graspmatch haptics evaluate DATA [--json]     leave-one-out table (the source's Table 2)
    graspmatch haptics train DATA --out MODEL     fit on all grasps, write the model (JSON)

``--out`` may name a new file or a model graspmatch wrote; any other file is
refused unless ``--force`` is given (checked before fitting).

DATA is a dataset folder (``manifest.json`` and ``.npy`` arrays; docs/haptics.md).
scikit-learn is imported by graspmatch.learn.haptics only when a predictor is fitted.
"""

from __future__ import annotations

import json
import sys

from graspmatch.cli.args import non_negative_int
from graspmatch.exceptions import InputError
from graspmatch.files import check_output_file
from graspmatch.learn.haptics import (ACTIVE_THRESHOLD, FEATURE_SETS, PredictorConfig,
                                      SuccessPredictor, evaluate, feature_matrix, is_model_file,
                                      load_dataset)

_COLUMNS = ("accuracy", "precision", "recall", "f1", "tp", "tn", "fp", "fn")


def add_arguments(parser):
    """Add the ``haptics`` actions to ``parser``; return the verb's handler."""
    sub = parser.add_subparsers(dest="haptics_action", metavar="ACTION")
    ev = sub.add_parser("evaluate", help="leave-one-out cross-validation of the three feature sets",
                        description="Leave-one-out cross-validation of Gaussian-process success "
                                    "classification on a dataset of executed grasps, for the feature "
                                    "sets haptics+score, haptics and score.")
    ev.add_argument("data", help="dataset folder (manifest.json and .npy files)")
    ev.add_argument("--json", action="store_true", help="machine-readable JSON on stdout")
    ev.add_argument("--feature-sets", nargs="+", choices=FEATURE_SETS, default=list(FEATURE_SETS),
                    help="feature sets to evaluate (default all three)")
    ev.add_argument("--active-threshold", type=float, default=ACTIVE_THRESHOLD,
                    help=f"taxel activity threshold, sensor units (default {ACTIVE_THRESHOLD:g})")
    ev.add_argument("--threshold", type=float, default=0.5,
                    help="success probability at which a grasp is predicted to succeed (default 0.5)")
    ev.add_argument("--restarts", type=non_negative_int, default=0,
                    help="random restarts of the kernel optimisation, >= 0 (default 0)")
    ev.set_defaults(haptics_run=_evaluate)

    tr = sub.add_parser("train", help="fit a success predictor on all grasps and write it as JSON")
    tr.add_argument("data", help="dataset folder")
    tr.add_argument("--out", required=True,
                    help="model file to write (.json): a new file, or a model graspmatch wrote")
    tr.add_argument("--force", action="store_true",
                    help="overwrite --out even when it is not a graspmatch model")
    tr.add_argument("--feature-set", choices=FEATURE_SETS, default="haptics")
    tr.add_argument("--active-threshold", type=float, default=ACTIVE_THRESHOLD)
    tr.add_argument("--restarts", type=non_negative_int, default=0,
                    help="random restarts of the kernel optimisation, >= 0 (default 0)")
    tr.add_argument("--json", action="store_true", help="machine-readable JSON on stdout")
    tr.set_defaults(haptics_run=_train)

    def handle(args) -> int:
        run = getattr(args, "haptics_run", None)
        if run is None:
            parser.print_usage(sys.stderr)
            print("graspmatch haptics: error: choose an action: evaluate or train", file=sys.stderr)
            return 2
        return run(args)

    return handle


def _check_threshold(value, name):
    if not 0.0 <= value <= 1.0:
        raise InputError(f"Expected {name} in [0, 1], got {value}")


def _evaluate(args) -> int:
    _check_threshold(args.threshold, "--threshold")
    ds = load_dataset(args.data)
    skipped = [fs for fs in args.feature_sets if fs != "haptics" and ds.score is None]
    if skipped:
        print(f"graspmatch haptics: the dataset has no score.npy; skipping {skipped}", file=sys.stderr)
    results = evaluate(ds, args.feature_sets, args.active_threshold, args.threshold,
                       PredictorConfig(n_restarts_optimizer=args.restarts))
    n, pos = len(ds), ds.positives
    if args.json:
        out = {"dataset": str(args.data), "hand": ds.hand, "grasps": n, "successes": pos,
               "failures": n - pos, "score_kind": ds.score_kind, "cv": "leave-one-out",
               "active_threshold": args.active_threshold, "threshold": args.threshold,
               "results": [{"feature_set": cv.feature_set, "features": list(cv.feature_names),
                            **cv.metrics.to_dict()} for cv in results]}
        print(json.dumps(out, indent=2))
        return 0
    print(f"dataset {args.data}: {n} grasps ({pos} successes, {n - pos} failures), hand {ds.hand or '?'}")
    if ds.score is not None and ds.score_kind:
        print(f"alignment score: {ds.score_kind}")
    print("leave-one-out cross-validation, Gaussian-process classification")
    header = f"{'features':16s}" + "".join(f"{c.upper() if len(c) == 2 else c:>10s}" for c in _COLUMNS)
    print(header)
    for cv in results:
        m = cv.metrics
        print(f"{cv.feature_set:16s}" + "".join(f"{getattr(m, c):10.2f}" for c in _COLUMNS[:4])
              + "".join(f"{getattr(m, c):10d}" for c in _COLUMNS[4:]))
    return 0


def _check_out(args):
    check_output_file(args.out, is_model_file, args.force,
                      what="a graspmatch success-predictor model", fix="pass --force")


def _train(args) -> int:
    _check_out(args)
    ds = load_dataset(args.data)
    X = feature_matrix(ds.haptic_features(args.active_threshold), ds.score, args.feature_set)
    model = SuccessPredictor(args.feature_set, args.active_threshold, ds.pad_names,
                             PredictorConfig(n_restarts_optimizer=args.restarts)).fit(X, ds.outcome)
    path = model.save(args.out, force=args.force)
    if args.json:
        print(json.dumps({"model": str(path), "feature_set": args.feature_set, "grasps": len(ds),
                          "kernel": model.to_dict()["kernel"]}, indent=2))
    else:
        print(f"wrote {path}: {args.feature_set} model on {len(ds)} grasps")
    return 0
