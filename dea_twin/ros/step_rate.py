"""The node in time: its achieved step rate, read from its own /diagnostics.

    python -m dea_twin.ros.step_rate --time-step 0.001 [--real-time-factor 0] [--seconds 6]
        [--json] [--domain 61]

Starts ``dea-twin run config/three_taxel_dynamic.yaml --ros-args -p time_step:=DT
-p real_time_factor:=RTF -p publish_rate:=2`` on loopback DDS (its own ROS_DOMAIN_ID) and
listens to ``/diagnostics``: the node reports the real-time factor it achieves
(simulated seconds per ROS second over its last second of steps, ``real_time_factor``)
and its simulated time (``sim_time``). With real_time_factor 0 (the default) the node
steps as fast as it can, so the factor is the most it can do: >= 1 means it keeps real
time at that time_step; with a factor asked, ``behind`` counts the reports that say the
node fell behind it (a WARN). The twin holds its start command (at rest), or with
``--toggle S`` a step of STEP_VOLTAGE on taxel 2 and back to 0, in turn every S seconds
of simulated time (read from the stamps of ``~/strokes_stamped``, which this tool then
subscribes to, as a controller would), so it rings (an integrator step costs more then:
the factor in motion). Toggling by wall time made the load depend on the node's own
speed: the slower it ran, the more commands fell on each simulated second.
Prints the last factor reported and the slope of sim_time over the messages' arrival
times.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

SCENE = Path(__file__).resolve().parents[2] / 'config' / 'three_taxel_dynamic.yaml'
START_TIMEOUT = 60.0      # [s] for the node's first /diagnostics
STEP_VOLTAGE = (0.0, 3000.0, 0.0)   # [V] the --toggle command (the bench's step response)


def listen(seconds: float, toggle: float = 0.0) -> list[tuple[float, float, float | None, bool]]:
    """(arrival [s, wall], sim_time [s], achieved factor or None, says 'behind') of every
    twin status; ``toggle`` > 0: the step command and 0 V in turn every ``toggle`` [s] of
    simulated time (the stamps of ~/strokes_stamped)."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from .topics import COMMAND_QOS, DIAGNOSTICS_QOS, STATE_QOS
    node = rclpy.create_node('dea_twin_step_rate')
    voltage = node.create_publisher(Float64MultiArray, '/dea_twin/voltage', COMMAND_QOS)
    seen: list[tuple[float, float, float | None, bool]] = []
    toggles = {'next': None, 'step': False}

    def on(msg) -> None:
        now = time.perf_counter()
        for st in msg.status:
            kv = {v.key: v.value for v in st.values}
            if kv.get('sim_time'):
                rtf = kv.get('real_time_factor') or None
                seen.append((now, float(kv['sim_time']), float(rtf) if rtf else None,
                             st.message.startswith('behind')))

    def on_state(msg) -> None:
        t = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        if not seen:
            return
        if toggles['next'] is None:
            toggles['next'] = t
        if t >= toggles['next']:
            toggles['step'] = not toggles['step']
            voltage.publish(Float64MultiArray(data=list(STEP_VOLTAGE) if toggles['step']
                                              else [0.0] * 3))
            toggles['next'] = t + toggle

    node.create_subscription(DiagnosticArray, '/diagnostics', on, DIAGNOSTICS_QOS)
    if toggle > 0:
        node.create_subscription(JointState, '/dea_twin/strokes_stamped', on_state, STATE_QOS)
    # the window starts at the node's first report (its start-up is not its step rate)
    start = time.perf_counter() + START_TIMEOUT
    while not seen and time.perf_counter() < start:
        rclpy.spin_once(node, timeout_sec=0.05)
    end = time.perf_counter() + seconds
    while seen and time.perf_counter() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    return seen


def measure(time_step: float, seconds: float, domain: int, real_time_factor: float = 0.0,
            toggle: float = 0.0) -> dict:
    from .env import loopback_env, stop_process
    env = loopback_env(domain)
    import os
    os.environ.update(env)
    proc = subprocess.Popen([sys.executable, '-m', 'dea_twin.cli', 'run', str(SCENE),
                             '--ros-args', '-p', f'time_step:={time_step!r}',
                             '-p', f'real_time_factor:={float(real_time_factor)!r}',
                             '-p', 'publish_rate:=2.0'],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    import rclpy
    rclpy.init()
    try:
        seen = listen(seconds, toggle)
    finally:
        rclpy.try_shutdown()
        stop_process(proc)
    err = proc.stderr.read().decode(errors='replace')[-500:] if proc.stderr else ''
    rec = {'time_step_s': time_step, 'real_time_factor_asked': real_time_factor,
           'toggle_s': toggle,
           'messages': len(seen), 'domain': domain,
           'behind': sum(b for *_, b in seen)}
    factors = [f for _, _, f, _ in seen if f is not None]
    rec['reported_factor'] = factors[-1] if factors else None
    if len(seen) >= 3:
        # the slope over the later messages (the first ones include the node's start)
        (w0, s0, *_), (w1, s1, *_) = seen[1], seen[-1]
        rec['slope_factor'] = (s1 - s0) / (w1 - w0) if w1 > w0 else None
    else:
        rec['slope_factor'] = None
        rec['error'] = err or 'no diagnostics from the node'
    f = rec['reported_factor']
    rec['steps_per_s'] = None if f is None else f / time_step
    return rec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--time-step', type=float, default=1e-3)
    ap.add_argument('--real-time-factor', type=float, default=0.0,
                    help='the factor asked (default 0: as fast as the node can)')
    ap.add_argument('--toggle', type=float, default=0.0,
                    help='a step command and back every S s of simulated time (default 0: at rest)')
    ap.add_argument('--seconds', type=float, default=6.0)
    ap.add_argument('--domain', type=int, default=None,
                    help='ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else 60 + pid % 40)')
    ap.add_argument('--json', action='store_true')
    args = ap.parse_args(argv)
    from .env import own_domain
    domain = args.domain if args.domain is not None else own_domain('ROS_DOMAIN_ID')
    rec = measure(args.time_step, args.seconds, domain, args.real_time_factor, args.toggle)
    if args.json:
        print(json.dumps(rec))
    else:
        print(f"time_step {rec['time_step_s']:g} s: achieved real-time factor "
              f"{rec['reported_factor']} (slope {rec['slope_factor']}), "
              f"{rec['messages']} messages, {rec['behind']} saying behind")
    return 0


if __name__ == '__main__':
    sys.exit(main())
