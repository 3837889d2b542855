"""`hetslam vocab train IMAGES... --out FILE`, `hetslam vocab train-default --out FILE`, `hetslam vocab info FILE`."""

from __future__ import annotations

import argparse
import time

from hetslam.features import ORBExtractor
from hetslam.vocab.default import DEFAULT_FEATURES, DEFAULT_K, DEFAULT_LEVELS, train_default_vocabulary
from hetslam.vocab.fileformat import default_vocabulary_path, load_vocabulary, save_vocabulary
from hetslam.vocab.images import expand_image_paths, image_descriptors
from hetslam.vocab.training import train_vocabulary


def add_commands(subparsers) -> None:
    p = subparsers.add_parser("vocab", help="train or inspect an ORB bag-of-words vocabulary",
                              description="ORB bag-of-binary-words vocabularies (DBoW2-style) for place recognition.")
    sub = p.add_subparsers(dest="vocab_command", metavar="SUBCOMMAND", required=True)

    t = sub.add_parser("train", help="train a vocabulary on images",
                       description="Extract ORB features of IMAGES (files or folders) and train a vocabulary tree "
                                   "by hierarchical k-majority clustering with TF-IDF word weights.")
    t.add_argument("images", nargs="+", help="image files or folders of images")
    _training_options(t)
    t.set_defaults(func=_run_train)

    d = sub.add_parser("train-default", help="train the default vocabulary on simulator renders",
                       description="Render simulator scenarios (seeds 1-3) and train on them: the recipe of "
                                   "the shipped hetslam/data/orb_vocab.hsv.")
    _training_options(d)
    d.set_defaults(func=_run_train_default)

    i = sub.add_parser("info", help="print a vocabulary file's parameters and load time")
    i.add_argument("file", nargs="?", default=None, help="vocabulary file (default: the shipped one)")
    i.set_defaults(func=_run_info)


def _training_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="vocabulary file to write (.hsv)")
    p.add_argument("--k", type=int, default=DEFAULT_K, help=f"branching factor (default {DEFAULT_K})")
    p.add_argument("--levels", type=int, default=DEFAULT_LEVELS, help=f"depth L (default {DEFAULT_LEVELS})")
    p.add_argument("--features", type=int, default=DEFAULT_FEATURES,
                   help=f"ORB features per image (default {DEFAULT_FEATURES})")
    p.add_argument("--seed", type=int, default=0, help="seed of the k-means++ seeding (default 0)")


def _report(vocab, out, seconds: float) -> None:
    print(f"wrote {out}: k={vocab.k} L={vocab.levels} {vocab.n_words} words, {vocab.n_nodes} nodes, "
          f"{out.stat().st_size / 1e6:.2f} MB, trained in {seconds:.1f} s")


def _run_train(args: argparse.Namespace) -> int:
    paths = expand_image_paths(args.images)
    descs = image_descriptors(paths, ORBExtractor(args.features))
    start = time.perf_counter()
    vocab = train_vocabulary(descs, k=args.k, levels=args.levels, seed=args.seed)
    seconds = time.perf_counter() - start
    _report(vocab, save_vocabulary(vocab, args.out), seconds)
    return 0


def _run_train_default(args: argparse.Namespace) -> int:
    start = time.perf_counter()
    vocab = train_default_vocabulary(k=args.k, levels=args.levels, n_features=args.features, seed=args.seed,
                                     progress=print)
    _report(vocab, save_vocabulary(vocab, args.out), time.perf_counter() - start)
    return 0


def _run_info(args: argparse.Namespace) -> int:
    path = default_vocabulary_path() if args.file is None else args.file
    start = time.perf_counter()
    vocab = load_vocabulary(path)
    ms = (time.perf_counter() - start) * 1e3
    n_weighted = int((vocab.idf > 0).sum())
    print(f"{path}: k={vocab.k} L={vocab.levels} words={vocab.n_words} (weighted {n_weighted}) "
          f"nodes={vocab.n_nodes} loaded in {ms:.1f} ms")
    return 0
