# SPDX-License-Identifier: Apache-2.0
"""
CellExecutor: the one executor of every pegflex process (a node alone, or the whole cell).

rclpy's MultiThreadedExecutor (Jazzy) has three gaps that matter when one process holds every
node of the cell: ``shutdown()`` does not wait for running callbacks (its wait is skipped), so
nodes get destroyed under callbacks still using them; its thread pool is never shut down, so its
non-daemon workers, with whatever they still run or have queued, are joined at interpreter exit,
after the nodes and the context are gone; and it submits a task again each time
``wait_for_ready_callbacks`` yields it until a pool thread has started it, so a busy pool fills
with no-op copies while the dispatch loop spins and holds the GIL. This executor
drives the public ``wait_for_ready_callbacks`` API with a pool it owns: ``shutdown(timeout)``
stops dispatching, drops queued work and waits, bounded, for the callbacks in flight;
``in_flight()`` and ``stacks()`` say which ones are still running. :func:`run_node` is every
node's ``main``: one node, its executor, the same bounded shutdown. A callback that raises is
logged with its node and the executor goes on (in one process, one node's bug must not stop the
others). Entities named ``inline`` (cheap service callbacks such as the density queries) run in
the spinning thread itself, without the hand-off to the pool and its latency, while
``inline_if`` says they are cheap (a density query whose density must first be rebuilt goes to
the pool, so the spinning thread goes on taking inserts off the wire).
"""

import concurrent.futures
import faulthandler
import functools
import sys
import threading
import traceback
from typing import Callable, Collection, Dict, List, Optional

from rclpy.context import Context
from rclpy.executors import (ConditionReachedException, Executor, ExternalShutdownException,
                             ShutdownException, TimeoutException)
from rclpy.node import Node


# [s] longest wait of the dispatch loop for a step to start or end, when the task it was handed
# is still in the pool
PROGRESS_WAIT = 0.005


class _Work:
    """One callback step handed to the pool: what it is, its task and the thread running it."""

    def __init__(self, what: str, handler=None) -> None:
        self.what = what
        self.handler = handler
        self.thread: Optional[int] = None


class CellExecutor(Executor):
    """
    Run callbacks in a pool of ``num_threads`` threads, with a bounded, waiting shutdown.

    :param num_threads: worker threads.
    :param report: called with the text of a callback's exception (default: stderr).
    :param inline: entities (services, subscriptions, timers) whose callbacks run in the
        spinning thread rather than in the pool.
    :param inline_if: asked, when an ``inline`` entity is ready, whether its callback is cheap
        now (default: always); when it returns False the callback goes to the pool.
    """

    def __init__(self, num_threads: int = 8, report: Optional[Callable[[str], None]] = None,
                 *, inline: Collection = (), inline_if: Optional[Callable[[], bool]] = None,
                 context: Optional[Context] = None) -> None:
        super().__init__(context=context)
        self._inline = set(inline)
        self._inline_if = inline_if or (lambda: True)
        self._pool = concurrent.futures.ThreadPoolExecutor(num_threads,
                                                           thread_name_prefix='cell')
        self._report = report or (lambda text: print(text, file=sys.stderr))
        self._lock = threading.Lock()
        self._in_flight: Dict[concurrent.futures.Future, _Work] = {}
        self._handlers: Dict[int, object] = {}  # the tasks queued or running, by id
        self._progress = threading.Event()  # a step started or ended in the pool
        self._submitted = 0  # steps handed to the pool
        self._held_back = 0  # times a task still in the pool was yielded again
        self._stopping = False

    def spin_once(self, timeout_sec: Optional[float] = None,
                  condition: Callable[[], bool] = lambda: False) -> None:
        """Wait for one ready callback and hand it to the pool; return once ``condition()``."""
        try:
            handler, entity, node = self.wait_for_ready_callbacks(timeout_sec, None, condition)
        except (ShutdownException, ExternalShutdownException, TimeoutException,
                ConditionReachedException):
            return
        except Exception:  # noqa: B902 - rclpy's RCLError on a wait set it cannot build
            # after shutdown() freed the guards, or once the context went down under the wait:
            # rclpy's SIGINT handler shuts the context down from its own thread, so it can
            # happen between wait_for_ready_callbacks' check of the context and its wait set
            if self._stopping or not self._context.ok():
                return
            raise
        work = _Work(f'{node.get_name() if node is not None else "executor"} '
                     f'{type(entity).__name__ if entity is not None else "task"}', handler)
        if entity is not None and entity in self._inline and self._inline_if():
            self._run(handler, work)
            return
        self._progress.clear()
        with self._lock:
            if self._stopping:
                return
            queued = id(handler) in self._handlers
            if queued:
                self._held_back += 1
            else:
                future = self._pool.submit(self._run, handler, work)
                self._in_flight[future] = work
                self._handlers[id(handler)] = handler
                self._submitted += 1
        if queued:
            # rclpy yields a task again as long as its step has not started: submitting it
            # again (as rclpy's MultiThreadedExecutor does) floods the pool with no-op copies
            # and turns this loop into a busy one that holds the GIL away from the callbacks
            # doing the work. Wait instead until a step starts or ends.
            self._progress.wait(PROGRESS_WAIT)
            return
        future.add_done_callback(functools.partial(self._done, handler))

    def spin_once_until_future_complete(self, future, timeout_sec=None) -> None:
        """Spin once, returning early when ``future`` is done."""
        future.add_done_callback(lambda _: self.wake())
        if not future.done():
            self.spin_once(timeout_sec)

    def _run(self, handler, work: _Work) -> None:
        work.thread = threading.get_ident()
        self._progress.set()
        if handler.done():
            return  # a second submission of a finished step
        handler()  # an rclpy Task: it keeps the callback's exception rather than raising it
        if not handler.done() or handler.cancelled() or handler.exception() is None:
            return
        error = handler.exception()
        if self._context.ok() and not self._stopping:
            self._report(f'a callback of {work.what} raised; the cell goes on:\n'
                         + ''.join(traceback.format_exception(error)))
        else:  # entities used while the executor or context shuts down: expected, one line
            # (e.g. an action's result handed to this executor after shutdown() freed its
            # guard condition: rclpy's 'NoneType' object has no attribute 'trigger')
            self._report(f'a callback of {work.what} raised during shutdown: {error!r}')

    def _done(self, handler, future: concurrent.futures.Future) -> None:
        with self._lock:
            self._in_flight.pop(future, None)
            self._handlers.pop(id(handler), None)
        self._progress.set()

    def stats(self) -> Dict[str, int]:
        """Return how many steps went to the pool and how often a queued one was held back."""
        with self._lock:
            return {'submitted': self._submitted, 'held_back': self._held_back}

    def in_flight(self) -> List[str]:
        """Return the callbacks running or queued in the pool, as 'node EntityType'."""
        with self._lock:
            return [work.what for work in self._in_flight.values()]

    def tasks_pending(self) -> bool:
        """
        Return whether a task handed to this executor is not done yet.

        A future's done callbacks run as such tasks (rclpy's Future schedules them with
        ``create_task``): an action server sends a goal's result from one, after the goal's
        execute callback has returned, so a node that lets its goals end before it stops
        spins until none is pending (arm_sim: the coordinator otherwise saw the server leave
        without the CANCELED result it had logged, once in a fresh-clone run).
        """
        with self._tasks_lock:
            return any(not task.done() for task, _, _ in self._tasks)

    def stacks(self) -> str:
        """Return the Python stacks of the pool threads still running a callback."""
        frames = sys._current_frames()
        with self._lock:
            running = [w for w in self._in_flight.values() if w.thread in frames]
        return '\n'.join(f'{w.what} (thread {w.thread}):\n'
                         + ''.join(traceback.format_stack(frames[w.thread])) for w in running)

    def shutdown(self, timeout_sec: Optional[float] = None) -> bool:
        """
        Stop dispatching, drop queued callbacks and wait for the running ones.

        :param timeout_sec: longest wait [s] for the callbacks in flight; None waits for ever.
        :return: True when no callback is running any more.
        """
        with self._lock:
            self._stopping = True
            pending = list(self._in_flight.items())
        # rclpy's part: the spin loop ends, the nodes are forgotten (its own wait is a no-op).
        super().shutdown(timeout_sec=0)
        self._pool.shutdown(wait=False, cancel_futures=True)
        for future, work in pending:
            if future.cancelled() and work.handler is not None:
                # never started: rclpy's Task.cancel closes its coroutine, which would otherwise
                # be collected unawaited ("RuntimeWarning: coroutine ... was never awaited")
                work.handler.cancel()
        # the queued ones are cancelled now; concurrent.futures.wait() would never count a future
        # cancelled that way as done (no worker notifies its waiters), so wait for the others only
        running = [f for f, _ in pending if not f.cancelled()]
        _, still = concurrent.futures.wait(running, timeout=timeout_sec)
        return not still


class StartupRefused(ValueError):
    """
    A node cannot start (e.g. a start-up parameter is invalid); the message says why.

    ``node``: the refusing node's name when :func:`construct_node` knew it (its logger's).
    """

    node: Optional[str] = None


def construct_node(factory: Callable[[], Node]) -> Node:
    """
    Build a node; a start-up parameter rclpy itself refuses becomes :class:`StartupRefused`.

    rclpy raises at ``declare_parameter`` for a value outside the descriptor's range or of
    the wrong type (``-p grid_u:=0``, ``-p grid_u:=abc``); its message names the parameter,
    the value and the range or type expected. A node class (or a ``functools.partial`` of
    one) whose constructor raises after ``Node.__init__`` (a refused parameter or store) is
    destroyed here, while the context is up and nothing spins, rather than by the garbage
    collector at interpreter exit, after ``rclpy.shutdown`` (rclpy's advice: a node's
    entities destroyed expressly; a refusing density_server once hung in its end, 0e5e2f8).
    """
    from rclpy.exceptions import ParameterException
    cls, args, kwargs = factory, (), {}
    if isinstance(factory, functools.partial):
        cls, args, kwargs = factory.func, factory.args, factory.keywords
    try:
        if not (isinstance(cls, type) and issubclass(cls, Node)):
            return factory()
        node = cls.__new__(cls)
        try:
            node.__init__(*args, **kwargs)
        except BaseException as err:
            name = _destroy_partial(node)
            if isinstance(err, (StartupRefused, ParameterException)):
                refused = (err if isinstance(err, StartupRefused) else
                           StartupRefused(f'invalid start-up parameter: {err}'))
                refused.node = refused.node or name
                raise refused from None
            raise
        return node
    except ParameterException as err:
        raise StartupRefused(f'invalid start-up parameter: {err}') from None


def _destroy_partial(node: Node) -> Optional[str]:
    """
    Destroy a node whose constructor raised; return its name (None: Node's own raised).

    The class's ``destroy_node`` first; should it fail on the half-built object (it may read
    what the constructor never made), rclpy's own.
    """
    try:
        name = node.get_name()
    except Exception:  # noqa: B902 - no handle yet (Node.__init__ itself raised): nothing made
        return None
    try:
        node.destroy_node()
    except Exception:  # noqa: B902 - the subclass's teardown needs what was never built
        try:
            Node.destroy_node(node)
        except Exception:  # noqa: B902 - already destroyed by the subclass's part
            pass
    return name


def validate_start_parameters(node: Node, validator: Callable) -> None:
    """
    Check a node's start-up parameters with the callback that checks ``param set``.

    One validation for both paths: values given at start (``-p``, a YAML) meet the same rule as
    values set later. :raises StartupRefused: with the validator's reason.
    """
    result = validator(list(node.get_parameters_by_prefix('').values()))
    if not result.successful:
        raise StartupRefused(f'invalid start-up parameter: {result.reason}')


# the stop a signal asks for (set by init's handler or, sooner, by spin_until_stopped's
# watcher of the wakeup fd)
_STOP = threading.Event()


def _on_signal(signum, frame) -> None:
    _STOP.set()


def init(args: Optional[List[str]] = None) -> None:
    """
    ``rclpy.init`` with pegflex's signal handling in place of rclpy's; call it from main.

    SIGINT and SIGTERM are recorded; :func:`spin_until_stopped` ends its spin at the next
    callback boundary and raises KeyboardInterrupt there, from its own frame (a signal that came
    before, while the node or its executor was being built, ends the spin as it starts). The
    context stays up: the process stops in order, as :func:`run_node` does after its spin (stop
    a motion, finish a file, destroy the node, then shut rclpy down). The handler raises
    nothing itself: an interrupt raised wherever the main thread happens to be landed inside
    rclpy's own bookkeeping (a Task half built in ``Future.__init__``, whose ``__del__`` then
    printed an AttributeError traceback at a busy node's stop in a fresh-clone CI run), or
    in the middle of building the executor, which then never existed for the stop. A callback
    the main thread runs is not interrupted: the stop waits for it to return.
    rclpy's handler instead shuts the context down from its own thread, under whatever the
    process's threads are doing with it: an executor just making its wait set fails
    (``RCLError: failed to initialize wait set: the given context is not valid``, rclpy's
    known race, ros2/ros2cli#854; a recorder stopped by SIGINT exited 1 with it in a
    fresh-clone suite run), and a publish or take can crash (exit -11: replay in CI before it
    stopped this way). A plain rclpy node spinning a 0.2 ms timer, stopped 80 times by SIGINT
    or SIGTERM: 10 failures (that RCLError) in one run, a -11 and a hang in others; 0 here.
    """
    import signal
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, _on_signal)


def spin_until_stopped(executor: Executor) -> None:
    """
    Spin ``executor`` in the main thread until a signal (:func:`init`) or its context's end.

    :raises KeyboardInterrupt: after a signal, once the callback in hand has returned.

    The main thread may be blocked in the executor's wait, where Python cannot run a signal
    handler: the signal's byte on ``signal.set_wakeup_fd``'s pipe wakes a watcher thread,
    which sets the stop and wakes the executor (``Executor.wake``, a guard condition); each
    wait is made with the stop as its condition (rclpy's ``wait_for_ready_callbacks``), so it
    returns at once. Written here: rclpy offers its own handler or none. An error of the spin
    once the context is down (shut down meanwhile by another thread) ends the spin as the
    shutdown does.
    """
    import os
    import signal
    import rclpy
    read, write = os.pipe()
    os.set_blocking(write, False)

    def watch() -> None:
        while os.read(read, 64):
            _STOP.set()
            executor.wake()
        os.close(read)
    previous = signal.set_wakeup_fd(write, warn_on_full_buffer=False)
    threading.Thread(target=watch, name='signal_watch', daemon=True).start()
    stop = _STOP.is_set
    try:
        # rclpy's own spin() is this loop over spin_once (its _is_shutdown has no accessor)
        while not stop() and executor.context.ok() and not executor._is_shutdown:
            _spin_once(executor, stop)
    except ExternalShutdownException:
        pass
    except RuntimeError:  # RCLError: a wait set on a context shut down meanwhile
        if rclpy.ok(context=executor.context):
            raise
    finally:
        signal.set_wakeup_fd(previous)
        os.close(write)  # the watcher reads the pipe's end and returns
    if stop():
        raise KeyboardInterrupt


#: the longest wait [s] of an executor that takes no stop condition (see _spin_once)
STOP_POLL = 0.1


def _spin_once(executor: Executor, stop: Callable[[], bool]) -> None:
    """Run one ready callback of ``executor``; its wait returns once ``stop()``."""
    if isinstance(executor, CellExecutor):
        executor.spin_once(condition=stop)
    elif hasattr(executor, '_spin_once_impl'):
        # rclpy's SingleThreadedExecutor and MultiThreadedExecutor: spin_once with a wait
        # condition (its public form, spin_once_until_future_complete, adds a done callback to
        # the future on every call: a node's lifetime of them)
        executor._spin_once_impl(None, stop)
    else:
        executor.spin_once(timeout_sec=STOP_POLL)


#: [s] the longest the end of a node's process may take once its executor has stopped (the node
#: closed and destroyed, rclpy shut down, the interpreter's exit), see :func:`bound_teardown`
TEARDOWN_LIMIT = 15.0


def bound_teardown(limit: float = TEARDOWN_LIMIT) -> None:
    """
    Arm the last resort of a process's end: past ``limit`` s, print every thread's stack, exit 1.

    A DDS participant's destruction can hang (Fast DDS 2.14: rcl_node_fini waiting on a
    discovery callback about a process that exited at the same moment, seen in a test client
    and in a density_server refusing its store, which logged its one FATAL line and did not
    exit within 30 s in a fresh-clone run). faulthandler's watchdog is a C thread, so it fires
    even inside a destructor at interpreter exit that holds the GIL; it is never cancelled: a
    process that ends sooner takes it with it. The one-process cell arms its own, after its
    shutdown timeout.
    """
    faulthandler.dump_traceback_later(limit, exit=True)


def run_node(factory: Callable[[], Node],
             executor: Optional[Callable[[Node], Executor]] = None, *,
             args: Optional[List[str]] = None, shutdown_timeout: Optional[float] = None,
             on_stop: Optional[Callable[[Node, Executor], None]] = None) -> int:
    """
    Run one node as a process until SIGINT or shutdown: every node's ``main``.

    :param factory: builds the node (after ``rclpy.init``).
    :param executor: builds the executor for the node (default rclpy's SingleThreadedExecutor).
    :param args: the process arguments (ROS arguments included).
    :param shutdown_timeout: longest wait [s] for callbacks in flight (a CellExecutor's).
    :param on_stop: called with (node, executor) before the executor shuts down (e.g. stop
        a motion); then, as the one-process cell does, the node is closed (``close()``, when
        it has one) and destroyed.
    :return: the exit code: 0, or 2 when the node refused to start (one FATAL line says why:
        its own validator's reason, or rclpy's for a value outside a declared range or type).
    Once the executor has stopped, the rest of the process's end is bounded by
    :func:`bound_teardown` (a process-wide watchdog: for a process's ``main``, not a call
    inside a longer-lived program).
    """
    from rclpy.executors import SingleThreadedExecutor
    import rclpy
    init(args)
    node: Optional[Node] = None
    spinner: Optional[Executor] = None
    code = 0
    try:
        node = construct_node(factory)
        spinner = executor(node) if executor is not None else SingleThreadedExecutor()
        spinner.add_node(node)
        spin_until_stopped(spinner)
    except StartupRefused as err:
        rclpy.logging.get_logger(err.node or getattr(factory, '__name__', 'node')).fatal(
            str(err))
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None and spinner is not None and on_stop is not None:
            on_stop(node, spinner)
        if spinner is not None:
            if isinstance(spinner, CellExecutor):
                spinner.shutdown(timeout_sec=shutdown_timeout)
            else:
                spinner.shutdown()
        bound_teardown()
        if node is not None:
            if hasattr(node, 'close'):
                node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
