"""Vocabulary file: round trip, corrupt / truncated / wrong-version / foreign files, the shipped
default vocabulary, and the `hetslam vocab` subcommands."""

import argparse
import struct
import time

import cv2
import numpy as np
import pytest

from hetslam.vocab import (
    FORMAT_VERSION,
    VocabularyError,
    VocabularyFileError,
    default_vocabulary_path,
    load_default_vocabulary,
    load_vocabulary,
    save_vocabulary,
    train_vocabulary,
)
from hetslam.vocab import cli as vocab_cli


@pytest.fixture(scope="module")
def vocab():
    rng = np.random.default_rng(0)
    return train_vocabulary([rng.integers(0, 256, (80, 32), dtype=np.uint8) for _ in range(6)], k=5, levels=3)


@pytest.fixture
def saved(vocab, tmp_path):
    return save_vocabulary(vocab, tmp_path / "v.hsv")


def test_round_trip(vocab, saved):
    back = load_vocabulary(saved)
    assert (back.k, back.levels, back.n_words) == (vocab.k, vocab.levels, vocab.n_words)
    assert np.array_equal(back.parent, vocab.parent) and np.array_equal(back.node_desc, vocab.node_desc)
    assert np.allclose(back.idf, vocab.idf, rtol=1e-6)  # stored as float32
    q = np.random.default_rng(1).integers(0, 256, (100, 32), dtype=np.uint8)
    b1, f1 = vocab.transform(q)
    b2, f2 = back.transform(q)
    assert f1 == f2 and b1.keys() == b2.keys()
    assert all(abs(b1[w] - b2[w]) < 1e-6 for w in b1)
    assert saved.stat().st_mode & 0o777 == 0o644


def test_truncated_file(saved):
    data = saved.read_bytes()
    saved.write_bytes(data[:-100])
    with pytest.raises(VocabularyFileError, match=rf"{saved}: truncated vocabulary file: .* of .* payload bytes"):
        load_vocabulary(saved)
    saved.write_bytes(data[:20])
    with pytest.raises(VocabularyFileError, match="shorter than its 48-byte header"):
        load_vocabulary(saved)


def test_corrupt_payload(saved):
    data = bytearray(saved.read_bytes())
    data[len(data) // 2] ^= 0xFF
    saved.write_bytes(bytes(data))
    with pytest.raises(VocabularyFileError, match=rf"{saved}: corrupt vocabulary file: payload checksum"):
        load_vocabulary(saved)


def test_wrong_version_and_foreign_files(saved, tmp_path):
    data = bytearray(saved.read_bytes())
    struct.pack_into("<I", data, 8, FORMAT_VERSION + 1)
    saved.write_bytes(bytes(data))
    with pytest.raises(VocabularyFileError, match=rf"{saved}: vocabulary format version {FORMAT_VERSION + 1} is not supported"):
        load_vocabulary(saved)
    text = tmp_path / "ORBvoc.txt"
    text.write_text("10 6  0 0\n" * 20)  # ORB-SLAM2's text vocabulary is not this format
    with pytest.raises(VocabularyFileError, match="not a hetslam vocabulary file"):
        load_vocabulary(text)
    with pytest.raises(VocabularyFileError, match="does not exist"):
        load_vocabulary(tmp_path / "missing.hsv")


def test_inconsistent_header(saved):
    data = bytearray(saved.read_bytes())
    n_nodes = struct.unpack_from("<I", data, 20)[0]
    struct.pack_into("<I", data, 20, n_nodes + 1)
    saved.write_bytes(bytes(data))
    with pytest.raises(VocabularyFileError, match="corrupt header"):
        load_vocabulary(saved)


def test_failed_save_keeps_the_old_file(vocab, saved, tmp_path):
    before = saved.read_bytes()
    with pytest.raises(VocabularyFileError, match="cannot write"):
        save_vocabulary(vocab, tmp_path / "no-such-folder" / "v.hsv")
    assert saved.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["v.hsv"]  # no temporary file left behind


def test_shipped_default_vocabulary_loads():
    path = default_vocabulary_path()
    start = time.perf_counter()
    vocab = load_default_vocabulary()
    ms = (time.perf_counter() - start) * 1e3
    print(f"default vocabulary {path.name}: {path.stat().st_size / 1e6:.2f} MB, k={vocab.k} L={vocab.levels}, "
          f"{vocab.n_words} words, loaded in {ms:.1f} ms")
    assert vocab.k == 10 and vocab.levels == 5
    assert vocab.n_words > 10000 and np.all(vocab.idf >= 0)
    assert path.stat().st_size < 8e6


def _run(argv):
    parser = argparse.ArgumentParser()
    vocab_cli.add_commands(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_train_and_info(tmp_path, capsys):
    rng = np.random.default_rng(3)
    folder = tmp_path / "images"
    folder.mkdir()
    for i in range(3):  # smooth random textures: enough FAST corners for ORB
        img = cv2.GaussianBlur(rng.integers(0, 256, (120, 160), dtype=np.uint8), (5, 5), 1.5)
        cv2.imwrite(str(folder / f"{i}.png"), cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX))
    out = tmp_path / "v.hsv"
    assert _run(["vocab", "train", str(folder), "--out", str(out), "--k", "4", "--levels", "3", "--features", "200"]) == 0
    assert "k=4 L=3" in capsys.readouterr().out
    assert load_vocabulary(out).k == 4
    assert _run(["vocab", "info", str(out)]) == 0
    assert "loaded in" in capsys.readouterr().out


def test_cli_bad_input(tmp_path):
    with pytest.raises(VocabularyError, match="no such image file or folder"):
        _run(["vocab", "train", str(tmp_path / "nothing"), "--out", str(tmp_path / "v.hsv")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(VocabularyError, match="folder holds no images"):
        _run(["vocab", "train", str(tmp_path / "empty"), "--out", str(tmp_path / "v.hsv")])
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    with pytest.raises(VocabularyError, match="cannot read as an image"):
        _run(["vocab", "train", str(bad), str(bad), "--out", str(tmp_path / "v.hsv")])
