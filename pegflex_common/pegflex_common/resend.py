# SPDX-License-Identifier: Apache-2.0
"""
A service request sent again while unanswered: the one loop of the coordinator and the clients.

DDS can drop a reply: right after ``wait_for_service`` the server may not have matched the
client's response reader yet, and rmw_fastrtps drops the reply after 100 ms (``failed to send
response (timeout): client will not receive response`` in the server's log), and a restarted
server's endpoints are matched again after a while. A request that may go twice (a query, or
one the server refuses) is therefore sent again every so often until one copy is answered;
every copy stays pending, so whichever answers first counts. A request that must go once is
sent with ``every`` None (one copy).
"""

import time
from typing import Any, Callable, List, Optional


def first_answer(send: Callable[[], Any], wait: Callable[[List[Any], float], Any],
                 timeout: float, every: Optional[float] = None,
                 drop: Optional[Callable[[Any], None]] = None,
                 on_resend: Optional[Callable[[int], None]] = None,
                 stop: Optional[Callable[[], bool]] = None) -> Any:
    """
    Return the first answer to copies of a request, or None after ``timeout`` seconds.

    :param send: sends one copy; returns its future.
    :param wait: ``wait(futures, seconds)`` returns the result of the first of ``futures`` done
        within ``seconds`` (spinning an executor or waiting for one that spins), else None.
    :param every: [s] a copy goes out this often while none has answered; None: one copy.
    :param drop: called with each copy still unanswered at the end (e.g. the client's
        ``remove_pending_request``).
    :param on_resend: called with the number of copies sent so far, before another goes out.
    :param stop: asked after each wait; True ends the call (None).
    """
    deadline = time.monotonic() + timeout
    every = timeout if every is None else every
    futures = [send()]
    try:
        while True:
            answer = wait(futures, max(min(every, deadline - time.monotonic()), 0.0))
            if answer is not None or time.monotonic() >= deadline or \
                    (stop is not None and stop()):
                return answer
            if on_resend is not None:
                on_resend(len(futures))
            futures.append(send())
    finally:
        if drop is not None:
            for future in futures:
                if not future.done():
                    drop(future)


def polled(futures: List[Any], seconds: float, interval: float = 0.002) -> Any:
    """
    Wait for :func:`first_answer` while another thread spins the executor: poll the futures.

    Returns the first done future's result, or None after ``seconds``.
    """
    deadline = time.monotonic() + seconds
    while True:
        for future in futures:
            if future.done():
                return future.result()
        if time.monotonic() >= deadline:
            return None
        time.sleep(interval)


def spun(executor: Any) -> Callable[[List[Any], float], Any]:
    """Return a ``wait`` for :func:`first_answer` that spins ``executor`` itself meanwhile."""
    def wait(futures: List[Any], seconds: float) -> Any:
        deadline = time.monotonic() + seconds
        while True:
            for future in futures:
                if future.done():
                    return future.result()
            left = deadline - time.monotonic()
            if left <= 0.0:
                return None
            executor.spin_once(timeout_sec=min(left, 0.05))
    return wait
