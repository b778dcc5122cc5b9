"""The driver's inbox: MAVSDK's threads hand telemetry to the event loop in batches."""

from __future__ import annotations

import asyncio
import threading

from mission.driver import Inbox


def test_messages_from_threads_reach_the_loop_in_order_in_few_wakeups():
    got: list[tuple[int, int, float]] = []

    def handler(data: tuple[int, int], t: float) -> None:
        got.append((data[0], data[1], t))

    async def main() -> Inbox:
        loop = asyncio.get_running_loop()
        inbox = Inbox(loop)

        def producer(k: int) -> None:
            for i in range(500):
                inbox.post(handler, (k, i), float(i))

        threads = [threading.Thread(target=producer, args=(k,)) for k in range(3)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()  # everything queued while the loop was not running its callbacks
        for _ in range(100):
            if len(got) == 1500:
                break
            await asyncio.sleep(0.01)
        return inbox

    inbox = asyncio.run(main())
    assert len(got) == 1500
    for k in range(3):  # each thread's messages in the order it posted them
        assert [i for kk, i, _ in got if kk == k] == list(range(500))
    assert all(t == float(i) for _, i, t in got)  # each with its own arrival time
    # posted while the loop waited in join(): one wake-up ran them all, not one each
    assert inbox.batches <= 3


def test_a_failing_handler_is_reported_and_the_rest_of_the_batch_still_runs():
    got: list[int] = []
    reported: list[str] = []

    def bad(data: int, t: float) -> None:
        raise ValueError("malformed")

    def good(data: int, t: float) -> None:
        got.append(data)

    async def main() -> None:
        loop = asyncio.get_running_loop()
        loop.set_exception_handler(lambda _loop, ctx: reported.append(ctx["message"]))
        inbox = Inbox(loop)
        inbox.post(good, 1, 0.0)
        inbox.post(bad, 2, 0.0)
        inbox.post(good, 3, 0.0)
        await asyncio.sleep(0.05)
        inbox.post(good, 4, 0.0)  # the inbox still wakes the loop after a failure
        await asyncio.sleep(0.05)

    asyncio.run(main())
    assert got == [1, 3, 4]
    assert reported == ["telemetry handler bad failed"]


def test_posting_after_the_loop_has_closed_is_ignored():
    loop = asyncio.new_event_loop()
    inbox = Inbox(loop)
    loop.close()
    inbox.post(lambda data, t: None, 0, 0.0)  # MAVSDK may still call back during teardown
