"""The ROS part of ``make demo``: twin, scripted controller and recorder as three processes,
once for the static twin and once for the twin in time (a recorded step response).

    from dea_twin.ros.demo import run_session
    run_session(pathlib.Path('out'))     # -> out/demo/ and out/step/ (bags), demo.png, step.png

All three run on loopback with the project's Fast DDS profile and a domain of
their own (``DEA_TWIN_DEMO_DOMAIN``, else 60 + pid % 40). The twin and the
recorder are stopped with SIGINT, so the recording is finished and complete.
"""

from __future__ import annotations

import pathlib
import subprocess
import sys
import time

from .env import loopback_env, own_domain, stop_process

SCENE = pathlib.Path(__file__).resolve().parents[2] / 'config' / 'three_taxel.yaml'
DYNAMIC_SCENE = SCENE.with_name('three_taxel_dynamic.yaml')


def _stop(proc: subprocess.Popen, name: str) -> int:
    if not stop_process(proc):
        print(f'demo: {name} did not stop on SIGINT; killed it', file=sys.stderr)
    return proc.returncode


def _session(out_dir: pathlib.Path, name: str, scene: pathlib.Path, controller: list[str],
             title: str, twin_args: tuple[str, ...] = ()) -> int:
    """One recorded session: twin on ``scene``, recorder into out_dir/name (a bag folder),
    the controller with ``controller`` arguments, then the recording summarised and
    plotted to out_dir/name.png. Returns 0 on success."""
    bag, png = out_dir / name, out_dir / f'{name}.png'
    domain = own_domain('DEA_TWIN_DEMO_DOMAIN')
    env = loopback_env(domain)
    py = [sys.executable, '-m', 'dea_twin.cli']
    print(f'demo: ROS 2 session on loopback, ROS_DOMAIN_ID={domain}, scene {scene.name}')
    t0 = time.monotonic()
    twin_argv = [*py, 'run', str(scene)] + (['--ros-args', *twin_args] if twin_args else [])
    twin = subprocess.Popen(twin_argv, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    recorder = subprocess.Popen([*py, 'record', '-o', str(bag), '--overwrite'], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    rc = 1
    try:
        ctl = subprocess.run([sys.executable, '-m', 'dea_twin.ros.controller', *controller],
                             env=env, capture_output=True, text=True, timeout=180)
        if ctl.returncode != 0:
            print(f'demo: controller failed:\n{ctl.stdout}{ctl.stderr}', file=sys.stderr)
        else:
            print(f'\n{title}')
            print(ctl.stdout.rstrip())
            rc = 0
    finally:
        rc_rec = _stop(recorder, 'recorder')
        rc_twin = _stop(twin, 'twin')
        for who, proc in (('recorder', recorder), ('twin', twin)):
            log = proc.stdout.read() if proc.stdout else ''
            if proc.returncode != 0:
                print(f'demo: {who} exited with {proc.returncode}:\n{log}', file=sys.stderr)
    if rc or rc_rec or rc_twin:
        return 1
    from ..recording.reader import format_summary, summarize
    print('\nRecording:')
    print(format_summary(summarize(bag)))
    plot = subprocess.run([*py, 'plot', str(bag), '-o', str(png)], env=env,
                          capture_output=True, text=True)
    if plot.returncode != 0:
        print(f'demo: plot failed: {plot.stderr}', file=sys.stderr)
        return 1
    print(f'\ndemo: {bag} and {png} written in {time.monotonic() - t0:.1f} s')
    return 0


def run_session(out_dir: pathlib.Path) -> int:
    """Run the demo sessions into ``out_dir``; returns 0 on success.

    1. The static twin (config/three_taxel.yaml) driven through each taxel in turn:
       out_dir/demo (a rosbag2 bag folder) and demo.png.
    2. The twin in time (config/three_taxel_dynamic.yaml): a 4000 V step on taxel 1,
       every 1 ms step published (the twin in time publishes each step; the scene's
       own 10 Hz heartbeat does not apply), so the spacers' ringing at ~100-200 Hz
       shows in out_dir/step and step.png; the table prints one row per 5 ms.
    """
    out_dir = pathlib.Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rc = _session(out_dir, 'demo', SCENE, ['--subscribers', '2', '--hold', '0.4'],
                  'Strokes at the end of each step (dea_twin over ROS 2):')
    if rc:
        return rc
    print()
    return _session(out_dir, 'step', DYNAMIC_SCENE,
                    ['--subscribers', '2', '--step', '4000,0,0', '--timeout', '120',
                     '--every', '0.005'],
                    'Step response in simulated time (dea_twin in time over ROS 2):')


if __name__ == '__main__':
    sys.exit(run_session(pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else 'out')))
