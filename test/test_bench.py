"""`dea-twin bench --quick` end to end (without the ROS latency part: test/ros covers it)."""


def test_bench_quick_runs(tmp_path, monkeypatch):
    from dea_twin.bench import scaling, workprecision
    from dea_twin import load_scene
    # a smaller bench for the test suite: two scenes, sizes up to 100
    monkeypatch.setattr(workprecision, 'scenes', lambda quick: {
        'nominal (N = 3)': load_scene(None), 'N = 10': load_scene(None, taxels=10, gravity=0.0,
                                                                  prestretch=0.01 * 10 / 3)})
    real = scaling.run_sizes
    monkeypatch.setattr(scaling, 'run_sizes', lambda sizes, updates: real([3, 100], 3))
    from dea_twin.cli import main
    assert main(['bench', '--quick', '--no-latency', '--json', '-o', str(tmp_path)]) == 0
    text = (tmp_path / 'BENCHMARKS.md').read_text()
    assert '## Work-precision' in text and '## Scaling' in text and 'numpy' in text
    for png in ('bench_wp_0.png', 'bench_wp_1.png', 'bench_scaling.png'):
        assert (tmp_path / png).stat().st_size > 1000
