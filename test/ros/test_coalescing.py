"""Newest wins, in process: commands that queue up while the node is busy are each
validated and counted, and only the newest valid one is solved."""

from __future__ import annotations

import time

import numpy as np
from helpers import assert_allclose

import dea_twin
from dea_twin.ros.topics import COMMAND_QOS

import rclpy  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

N_COMMANDS = 20
BAD = 7                       # this one is out of range: refused, not coalesced


def command(k: int) -> list[float]:
    return [0.0, 1.5 if k == BAD else (k + 1) / N_COMMANDS, 0.0]


def test_queued_commands_coalesce_to_the_newest(ros_env, probe):
    from dea_twin.ros.twin_node import TwinNode
    node = TwinNode(namespace='/coalescing')
    try:
        pub = probe.pub(Float64MultiArray, '/coalescing/dea_twin/activation', COMMAND_QOS)
        end = time.monotonic() + 20
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            probe.spin_for(0.05)
            rclpy.spin_once(node, timeout_sec=0.01)
        assert pub.get_subscription_count() > 0, 'the in-process twin did not match'
        probe.spin_for(0.3)
        # The node is not spun while the commands arrive: they queue in its reader.
        for k in range(N_COMMANDS):
            pub.publish(Float64MultiArray(data=command(k)))
        time.sleep(1.0)
        end = time.monotonic() + 10
        while node.counters.received < N_COMMANDS and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.1)
        c = node.counters
        assert c.received == N_COMMANDS, c
        assert c.refused == 1, c
        assert c.received == c.solved + c.coalesced + c.refused, c
        # One callback took the whole queue (a few solves at most if delivery straggled).
        assert c.solved <= 3 and c.coalesced >= N_COMMANDS - 1 - 3, c
        newest = dea_twin.Twin(dea_twin.load_scene(None)).update(activation=command(N_COMMANDS - 1))
        assert_allclose(node._twin.state.stroke, newest.stroke, rtol=1e-6, atol=1e-11)
        assert np.array_equal(node._twin.state.activation, command(N_COMMANDS - 1))
    finally:
        node.destroy_node()
