"""The rate of a viewer feed: which messages of a per-tick stream a live view is sent. No rclpy.

A lockstep graph publishes 1000+ states a second, and every reader of the per-tick topics costs the publisher and
the reader's process a delivery per message, whatever the reader keeps. A view needs a rate of wall time, not
every tick, so sim_node and the outer loop publish a copy of the state and of the setpoint on ``viewer/...``
topics at most ``viewer_feed_rate_hz`` times a second (docs/recording.md), and the live view reads those.
"""

from __future__ import annotations


class FeedRate:
    """Passes ``rate_hz`` calls a second of a monotonic clock on average, no two closer than 0.75 of a period;
    0 = every call.

    Call k + 1 is due a period after call k was due, less a quarter period of slack, so that a 100 Hz stream with
    jitter fed at 50 Hz passes every other message rather than every third. After a stall the next call passes at
    once and the schedule restarts from it: no burst of catch-up calls.
    """

    def __init__(self, rate_hz: float) -> None:
        if not rate_hz >= 0.0:  # NaN too
            raise ValueError(f"viewer feed rate must be >= 0 Hz, got {rate_hz!r}")
        self.period_s = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.slack_s = 0.25 * self.period_s
        self.next_s = float("-inf")

    def due(self, now_s: float) -> bool:
        """Whether the message at monotonic time ``now_s`` (s) goes to the feed; records it if so."""
        if now_s < self.next_s - self.slack_s:
            return False
        # early by up to the slack: the schedule keeps its phase; late: it restarts from now
        self.next_s = max(self.next_s + self.period_s, now_s + self.period_s)
        return True
