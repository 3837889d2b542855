"""The local mapper in a child process, so tracking and mapping use both cores instead of sharing
one interpreter lock. Messages cross as pickles (they are already copies); at the end the child
sends its LocalMapper back, map and timings included, for the run's outputs. An observer may have
the child prepare what it needs of each map update (prepare_updates_with), so that this work is not
done on the tracker's side.

Inside the child, local mapping runs in its main thread and loop closing (with its global BA) in
threads beside it (hetslam.system.loop_thread): local mapping hands each keyframe over and goes on,
and pauses between keyframes only while a loop correction or a global BA merge asks it to."""

from __future__ import annotations

import importlib
import multiprocessing as mp
import pickle
import queue
import signal

from hetslam.map.messages import InitialMap, NewKeyFrame, ResetMap
from hetslam.system.loop_thread import LocalMappingStop, LoopClosingThread

_FINISH = "finish"
_PROCESSED = ("processed",)  # wakes a parent blocked in poll() as soon as a keyframe is done
_PREPARE = "prepare"  # (_PREPARE, "module:function"): apply it to every map update from now on
_PREPARED = "prepared"  # (_PREPARED, update, what the function made of it)


def _emit_prepared(outbox, path: str):
    """The mapper's emit with an observer's preparer ("module:function") applied to each update. An
    observer's helper never stops mapping: if it cannot be imported or fails, the update goes alone."""
    module, _, name = path.partition(":")
    try:
        prepare = getattr(importlib.import_module(module), name)
    except Exception:  # (ImportError, AttributeError, or the module's own error)
        return outbox.put

    def emit(update) -> None:
        try:
            prepared = prepare(update)
        except Exception:
            prepared = None
        outbox.put((_PREPARED, update, prepared))

    return emit


def _serve(mapper, inbox, outbox, processed, abort_ba) -> None:
    # Ctrl-C goes to the parent, which then asks for the map so far (finish) instead of losing it
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    mapper.emit = outbox.put
    mapper.abort_ba = abort_ba
    mapper.early_update = True  # the tracker runs beside this process: new points before the local BA
    stop = LocalMappingStop()
    # a closed loop goes to the parent beside the map updates (its observer shows it; the tracker skips it)
    loop = (LoopClosingThread(mapper, stop, on_loop=lambda record, _timing: outbox.put(record))
            if mapper.loop_closer is not None else None)
    try:
        finishing = False
        while True:
            stop.pause_if_requested()  # between keyframes: a loop correction / global BA merge
            if loop is not None and loop.error is not None:
                raise RuntimeError(loop.error)
            try:
                msg = inbox.get(timeout=0.005)
            except queue.Empty:
                msg = None
            while msg is not None:
                if msg == _FINISH:
                    finishing = True
                elif isinstance(msg, tuple) and msg and msg[0] == _PREPARE:
                    mapper.emit = _emit_prepared(outbox, msg[1])
                else:
                    if isinstance(msg, ResetMap):  # queued keyframes are dropped: count them as done
                        with processed.get_lock():
                            processed.value += len(mapper.queue)
                        outbox.put(_PROCESSED)
                    if loop is not None and isinstance(msg, (ResetMap, InitialMap)):
                        loop.reset()
                    mapper.receive(msg)
                try:
                    msg = inbox.get_nowait()
                except queue.Empty:
                    msg = None
            while mapper.step():
                with processed.get_lock():
                    processed.value += 1
                outbox.put(_PROCESSED)
                if not finishing:
                    break
                stop.pause_if_requested()
            if finishing and not mapper.queue and loop is not None and not loop.idle():
                continue  # loop closing and its global BA end first (they may still pause local mapping)
            if finishing and not mapper.queue:
                if loop is not None:
                    loop.close()
                    if loop.error is not None:
                        raise RuntimeError(loop.error)
                stop.set_finished()
                mapper.emit = mapper.abort_ba = None  # neither crosses back
                outbox.put(("mapper", pickle.dumps(mapper, protocol=pickle.HIGHEST_PROTOCOL)))
                return
    except BaseException as exc:  # reported to the parent, which raises it
        outbox.put(("error", repr(exc)))


class MapperProcess:
    def __init__(self, mapper) -> None:
        ctx = mp.get_context("fork")  # the child starts from the parent's loaded modules and state
        self._inbox = ctx.Queue()
        self._outbox = ctx.Queue()
        self._processed = ctx.Value("q", 0)
        self._abort_ba = ctx.Event()  # the tracker's InterruptBA, read by the mapper's local BA
        self._sent = 0
        self._updates: list[tuple[object, object]] = []  # (message, what the preparer made of it, or None)
        self.error: str | None = None
        self.result = None
        self._proc = ctx.Process(target=_serve, args=(mapper, self._inbox, self._outbox, self._processed, self._abort_ba),
                                 name="hetslam-mapper", daemon=True)
        self._proc.start()

    def send(self, msg) -> None:
        if isinstance(msg, NewKeyFrame):
            self._sent += 1
            self._abort_ba.set()  # ORB-SLAM2 InsertKeyFrame: a new keyframe stops the local BA running
        self._inbox.put(msg)

    def prepare_updates_with(self, function: str) -> None:
        """Have the child apply `function` ("module:function", importable there) to every map update it
        sends from now on; drain_prepared hands the result out beside the update."""
        self._inbox.put((_PREPARE, function))

    def idle(self) -> bool:
        return self._processed.value >= self._sent

    def backlog(self) -> int:
        """Keyframes sent and not processed yet (the one being processed included)."""
        return max(0, self._sent - self._processed.value)

    def interrupt_ba(self) -> None:
        """Stop the mapper's running local BA after its current iteration (ORB-SLAM2 InterruptBA)."""
        self._abort_ba.set()

    def poll(self, timeout_s: float = 0.0) -> int:
        """Move what the child sent into place: updates, its error, or its final mapper. Returns the count."""
        n = 0
        while True:
            try:
                item = self._outbox.get(timeout=timeout_s) if timeout_s else self._outbox.get_nowait()
            except queue.Empty:
                break
            timeout_s, n = 0.0, n + 1
            if item == _PROCESSED:
                continue
            if isinstance(item, tuple) and item and item[0] == "error":
                self.error = item[1]
            elif isinstance(item, tuple) and item and item[0] == "mapper":
                self.result = pickle.loads(item[1])
            elif isinstance(item, tuple) and item and item[0] == _PREPARED:
                self._updates.append((item[1], item[2]))
            else:  # a map update, or a closed loop's record
                self._updates.append((item, None))
        if self.error is None and self.result is None and not self._proc.is_alive():
            self.error = f"the mapper process exited (code {self._proc.exitcode}) without a result"
        return n

    def drain_prepared(self) -> list[tuple[object, object]]:
        """What the child sent since the last drain: (message, what the preparer made of it, or None)."""
        self.poll()
        out, self._updates = self._updates, []
        return out

    def finish(self, timeout_s: float = 600.0):
        """Process what is queued, stop the child, and return its LocalMapper (None on failure)."""
        if self.result is None and self.error is None:
            self._inbox.put(_FINISH)
        while self.result is None and self.error is None:
            if self.poll(timeout_s) == 0 and self.result is None and self.error is None:
                self.error = f"the mapper process gave no result within {timeout_s:.0f} s"
        self._proc.join(timeout=10)
        if self._proc.is_alive():
            self._proc.terminate()
        return self.result

    def close(self) -> None:
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5)
