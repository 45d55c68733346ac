"""The virtual clock: integer time, deterministic order, periodic tasks, drift and jitter."""

import numpy as np
import pytest

from canbench.plant.kernel import MAX_TIME_NS, NS_PER_S, Kernel, KernelError


def test_events_run_in_time_order_then_in_scheduling_order():
    kernel = Kernel()
    seen = []
    kernel.call_at(200, lambda: seen.append("late"))
    kernel.call_at(100, lambda: seen.append("first"))
    kernel.call_at(100, lambda: seen.append("second"))
    kernel.run_for(1e-6)
    assert seen == ["first", "second", "late"]
    assert kernel.now_ns == 1000


def test_periodic_task_ticks_exactly_with_no_float_drift():
    kernel = Kernel()
    task = kernel.every(0.001, lambda: None)
    kernel.run_for(600.0)  # ten minutes of 1 kHz ticks: 600 000 exact periods
    assert task.ticks == 600_001  # the tick at t=0 and one per period up to t=600 s


def test_offset_delays_the_first_tick():
    kernel = Kernel()
    times = []
    kernel.every(0.01, lambda: times.append(kernel.now_ns), offset_s=0.003)
    kernel.run_for(0.025)
    assert times == [3_000_000, 13_000_000, 23_000_000]


def test_clock_drift_in_ppm_shortens_a_fast_oscillators_period():
    kernel = Kernel()
    fast = kernel.every(0.001, lambda: None, drift_ppm=100.0)
    nominal = kernel.every(0.001, lambda: None)
    kernel.run_for(100.0)
    # 100 ppm fast gains 10 ms in 100 s: ten extra ticks of 1 ms
    assert fast.ticks - nominal.ticks == 10


def test_jitter_is_seeded_bounded_and_does_not_accumulate():
    def tick_times(seed):
        kernel = Kernel(seed)
        times = []
        kernel.every(0.001, lambda: times.append(kernel.now_ns), jitter_s=0.0002, name="t")
        kernel.run_for(0.1)
        return times

    times = tick_times(7)
    assert times == tick_times(7)
    assert times != tick_times(8)
    for k, t in enumerate(times):
        assert 1_000_000 * k <= t < 1_000_000 * k + 200_000


def test_run_until_stops_when_the_predicate_holds():
    kernel = Kernel()
    counter = []
    kernel.every(0.01, lambda: counter.append(1))
    assert kernel.run_until(lambda: len(counter) == 5, timeout_s=1.0)
    assert kernel.now_ns == 40_000_000
    assert not kernel.run_until(lambda: len(counter) > 1000, timeout_s=0.05)
    assert kernel.now_ns == 90_000_000


def test_cancelled_events_do_not_run():
    kernel = Kernel()
    seen = []
    handle = kernel.call_later(0.5, lambda: seen.append(1))
    handle.cancel()
    kernel.run_for(1.0)
    assert seen == []


def test_events_at_one_instant_keep_scheduling_order_through_cancels_and_new_arrivals():
    kernel = Kernel()
    seen = []

    def first():
        seen.append("first")
        kernel.call_at(100, lambda: seen.append("scheduled while running"))
        kernel.call_at(100, lambda: seen.append("before the rest"), priority=5)

    kernel.call_at(100, first)
    dropped = kernel.call_at(100, lambda: seen.append("cancelled"))
    kernel.call_at(100, lambda: seen.append("third"))
    dropped.cancel()
    assert not dropped.pending
    kernel.run_for(1e-6)
    assert seen == ["first", "before the rest", "third", "scheduled while running"]


def test_a_handle_cancels_only_its_own_event():
    kernel = Kernel()
    seen = []

    def tick():
        seen.append(kernel.now_ns)

    old = kernel.call_at(100, tick)
    kernel.run_for(1e-6)  # old has run
    kernel.call_at(kernel.now_ns, tick)  # same callback, same priority, a later instant
    new = kernel.call_at(2000, tick)
    old.cancel()  # a no-op: it already ran
    assert not old.pending and new.pending
    kernel.run_for(1e-6)
    assert seen == [100, 1000, 2000]


def test_a_stopped_task_leaves_no_event_behind():
    kernel = Kernel()
    task = kernel.every(0.001, lambda: None)
    kernel.run_for(0.0025)
    task.stop()
    assert kernel.next_event_ns() is None
    kernel.run_for(0.01)
    assert task.ticks == 3


def test_random_streams_depend_on_seed_and_name_only():
    assert Kernel(1).rng("a").random() == Kernel(1).rng("a").random()
    assert Kernel(1).rng("a").random() != Kernel(1).rng("b").random()
    assert Kernel(1).rng("a").random() != Kernel(2).rng("a").random()


@pytest.mark.parametrize(
    "bad",
    [
        lambda k: k.call_at(-1, lambda: None),
        lambda k: k.every(0.0, lambda: None),
        lambda k: k.every(-1.0, lambda: None),
        lambda k: k.run_for(-1.0),
        lambda k: k.call_later(-0.1, lambda: None),
        lambda k: k.call_at(MAX_TIME_NS + 1, lambda: None),
        lambda k: k.call_at(0, lambda: None, priority=256),
    ],
)
def test_impossible_requests_are_clear_errors(bad):
    with pytest.raises(KernelError):
        bad(Kernel())


def test_time_cannot_be_advanced_from_inside_an_event():
    kernel = Kernel()
    errors = []

    def nested():
        try:
            kernel.run_for(1.0)
        except KernelError as exc:
            errors.append(exc)

    kernel.call_at(0, nested)
    kernel.run_for(0.1)
    assert len(errors) == 1
    assert kernel.now_ns == NS_PER_S // 10


def test_events_run_in_time_priority_and_scheduling_order():
    kernel = Kernel()
    rng = np.random.default_rng(7)
    seen = []
    expected = []
    for n in range(500):
        time_ns = int(rng.integers(0, 50))
        priority = int(rng.integers(0, 3))
        handle = kernel.call_at(time_ns, lambda n=n: seen.append(n), priority)
        if rng.random() < 0.2:
            handle.cancel()
        else:
            expected.append((time_ns, priority, n))
    kernel.run_for(1e-6)
    assert seen == [n for _, _, n in sorted(expected)]


def test_a_timer_runs_once_per_arming_and_refuses_a_second_arming():
    kernel = Kernel()
    seen = []
    timer = kernel.timer(lambda: seen.append(kernel.now_ns))
    timer.arm_at(100)
    assert timer.armed
    with pytest.raises(KernelError):
        timer.arm_at(200)
    kernel.run_for(1e-6)
    assert not timer.armed
    timer.arm_at(1500)
    kernel.run_for(1e-6)
    assert seen == [100, 1500]
