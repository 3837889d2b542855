"""An observer's map-update preparer runs in the mapper's process (system/mapper_process.py): what it
makes goes out beside the update, and a preparer that cannot be imported or fails never stops mapping."""

from __future__ import annotations

import pickle

import numpy as np

from hetslam.map.messages import MapUpdate, PointState
from hetslam.system.mapper_process import _PREPARED, _emit_prepared
from hetslam.viewer.drop_queue import MAP
from hetslam.viewer.model import MapDelta


class _Outbox(list):
    put = list.append


def test_the_viewers_preparer_sends_the_cut_down_update_beside_it():
    out = _Outbox()
    upd = MapUpdate("r", 3, points=[PointState(7, np.array([1.0, 2.0, 3.0]), np.zeros(32, np.uint8), np.zeros(3),
                                               1.0, 2.0, 1, 1)])
    _emit_prepared(out, "hetslam.viewer.model:pickled_map_item")(upd)
    (tag, sent, prepared), = out
    assert tag == _PREPARED and sent is upd
    kind, delta = pickle.loads(prepared)
    assert kind == MAP and isinstance(delta, MapDelta)
    assert delta.point_ids.tolist() == [7] and delta.pos.tolist() == [[1.0, 2.0, 3.0]]


def test_a_preparer_that_cannot_be_imported_or_fails_leaves_the_update_alone():
    out = _Outbox()
    _emit_prepared(out, "no.such.module:prepare")("update")
    assert out == ["update"]
    out = _Outbox()
    _emit_prepared(out, "math:sqrt")("not a number")  # raises TypeError inside
    assert out == [(_PREPARED, "not a number", None)]
