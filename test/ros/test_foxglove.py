"""``dea-twin run --foxglove``: the twin over the Foxglove WebSocket protocol, a plain client.

The client speaks the Foxglove WebSocket protocol itself (the ``websockets``
package): serverInfo and advertise in, subscribe out, binary messageData frames
in (opcode 1, uint32 subscription id, uint64 log time, payload). It offers both
subprotocol names: ``foxglove.sdk.v1`` (what foxglove-sdk 0.30 accepts; it
refuses the older name with HTTP 400) and ``foxglove.websocket.v1``. CDR payloads are
decoded with rosbags' deserializer, the scene with protobuf from the
FileDescriptorSet the server advertised: nothing of the foxglove SDK is trusted.
Expected values come from ``dea_twin.Twin`` in this process.
"""

from __future__ import annotations

import base64
import json
import re
import struct
import time

import numpy as np
import pytest

import dea_twin
from conftest import SCENE
from dea_twin.recording import message_definition
from dea_twin.ros.topics import COMMAND_QOS, TOPICS

ws_client = pytest.importorskip('websockets.sync.client', reason='websockets is not installed')
pytest.importorskip('foxglove', reason='foxglove-sdk is not installed')
descriptor_pool = pytest.importorskip('google.protobuf.descriptor_pool', reason='no protobuf')
from google.protobuf import descriptor_pb2, message_factory  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

TS = get_typestore(Stores.ROS2_JAZZY)
NS = '/left'
TWIN = f'{NS}/dea_twin'
ATOL_M = 1e-11


def _port(procs, proc, timeout=20.0) -> int:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = re.search(r'Foxglove on ws://127\.0\.0\.1:(\d+)', procs.log(proc))
        if m:
            return int(m.group(1))
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    raise AssertionError('no Foxglove server line:\n' + procs.log(proc))


def _protobuf_class(schema_name: str, schema_b64: str):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


SUBPROTOCOLS = ['foxglove.sdk.v1', 'foxglove.websocket.v1']


class Client:
    """A bounded Foxglove WebSocket protocol client over an open connection."""

    def __init__(self, ws):
        self.ws = ws
        assert ws.subprotocol in SUBPROTOCOLS
        self.info: dict = {}
        self.channels: dict[str, dict] = {}
        self.subs: dict[int, dict] = {}

    def read_advertised(self, topics: set[str], timeout: float = 10.0) -> None:
        end = time.monotonic() + timeout
        while not (self.info and topics <= set(self.channels)):
            left = end - time.monotonic()
            assert left > 0, f'advertised {sorted(self.channels)}, wanted {sorted(topics)}'
            msg = self.ws.recv(timeout=left)
            if isinstance(msg, str):
                d = json.loads(msg)
                if d['op'] == 'serverInfo':
                    self.info = d
                elif d['op'] == 'advertise':
                    self.channels.update({c['topic']: c for c in d['channels']})

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for i, t in enumerate(topics, start=1):
            self.subs[i] = self.channels[t]
            subs.append({'id': i, 'channelId': self.channels[t]['id']})
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))

    def frames(self, timeout: float):
        """(topic, log_time_ns, payload) of each messageData frame until timeout."""
        end = time.monotonic() + timeout
        while (left := end - time.monotonic()) > 0:
            try:
                msg = self.ws.recv(timeout=left)
            except TimeoutError:
                return
            if isinstance(msg, bytes) and msg[0] == 0x01:
                sub_id, log_time = struct.unpack_from('<IQ', msg, 1)
                yield self.subs[sub_id]['topic'], log_time, msg[13:]


def test_foxglove_serves_the_topics_and_the_scene(procs, probe):
    proc = procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(SCENE), '--foxglove', '0',
                                '--ros-args', '-r', f'__ns:={NS}', '-p', 'publish_rate:=20.0'])
    with ws_client.connect(f'ws://127.0.0.1:{_port(procs, proc)}', subprotocols=SUBPROTOCOLS,
                           open_timeout=10) as ws:
        client = Client(ws)
        names = {t.resolve(TWIN): t for t in TOPICS}
        scene_topic = f'{TWIN}/scene'
        client.read_advertised(set(names) | {scene_topic})
        assert client.info['name'].startswith('dea_twin')
        for name, t in names.items():    # the same topics, as rosbag2 would describe them
            ch = client.channels[name]
            assert (ch['encoding'], ch['schemaName'], ch['schemaEncoding']) == \
                ('cdr', t.type, 'ros2msg')
            assert ch['schema'] == message_definition(t.type)
        sc = client.channels[scene_topic]
        assert (sc['encoding'], sc['schemaName']) == ('protobuf', 'foxglove.SceneUpdate')
        SceneUpdate = _protobuf_class(sc['schemaName'], sc['schema'])

        # nothing is subscribed in ROS while no Foxglove client watches (the twin skips
        # the outputs nobody reads), and the strokes are once a client subscribes
        strokes_readers = lambda: len(probe.node.get_subscriptions_info_by_topic(  # noqa: E731
            f'{TWIN}/strokes'))
        probe.spin_for(0.5)
        assert strokes_readers() == 0
        client.subscribe([f'{TWIN}/strokes', scene_topic, '/diagnostics'])
        probe.wait_for(lambda: strokes_readers() == 1, timeout=10, what='the bridge subscribing')
        cmd = probe.pub(Float64MultiArray, f'{TWIN}/voltage', COMMAND_QOS)
        probe.wait_for(lambda: cmd.get_subscription_count() >= 1, timeout=20, what='the twin')
        volts = [3000.0, 0.0, 1500.0]
        state = dea_twin.Twin(dea_twin.load_scene(SCENE)).update(voltage=volts)
        strokes_ok = scene_ok = diag_ok = False
        end = time.monotonic() + 20.0
        while not (strokes_ok and scene_ok and diag_ok) and time.monotonic() < end:
            # the same command again each round (idempotent): the first may go out
            # before the twin's reader has matched the probe's writer
            cmd.publish(Float64MultiArray(data=volts))
            for topic, log_time, payload in client.frames(timeout=1.0):
                assert abs(log_time - time.time_ns()) < 30e9
                if topic.endswith('/strokes'):
                    msg = TS.deserialize_cdr(payload, 'std_msgs/msg/Float64MultiArray')
                    strokes_ok = strokes_ok or bool(np.allclose(msg.data, state.stroke, rtol=1e-6,
                                                                atol=ATOL_M))
                elif topic == '/diagnostics':
                    msg = TS.deserialize_cdr(payload, 'diagnostic_msgs/msg/DiagnosticArray')
                    diag_ok = diag_ok or msg.status[0].hardware_id == TWIN
                elif topic == scene_topic:
                    scene = SceneUpdate.FromString(payload)
                    ents = {e.id: e for e in scene.entities}
                    assert {'membrane/0', 'spacers/0', 'bias_springs/0', 'spacer_centres/0'} <= \
                        set(ents)
                    assert all(e.frame_id == 'dea_array' for e in ents.values())
                    g = np.array([[s.pose.position.x, s.pose.position.z]
                                  for s in ents['spacer_centres/0'].spheres])
                    if g.shape == state.points.G.shape and np.allclose(g, state.points.G, rtol=0,
                                                                       atol=ATOL_M):
                        membrane = ents['membrane/0'].lines[0]
                        assert len(membrane.points) == 8 * len(state.stroke)    # 4 segments each
                        assert len(ents['spacers/0'].lines[0].points) == 2 * len(state.stroke)
                        assert len(ents['bias_springs/0'].lines[0].points) == 2 * len(state.stroke)
                        assert all(p.y == 0.0 for p in membrane.points)
                        scene_ok = True
                if strokes_ok and scene_ok and diag_ok:
                    break
        assert strokes_ok and scene_ok and diag_ok, (strokes_ok, scene_ok, diag_ok)
    probe.wait_for(lambda: strokes_readers() == 0, timeout=10, what='the bridge unsubscribing')
    assert procs.stop(proc) == 0, procs.log(proc)


def test_foxglove_bad_port_is_one_line(procs):
    proc = procs.start('twin_badport', ['-m', 'dea_twin.cli', 'run', str(SCENE), '--foxglove',
                                        '70000'])
    assert proc.wait(20) == 2
    log = procs.log(proc)
    assert 'Traceback' not in log and '70000' in log and log.strip().count('\n') == 0, log


def test_shipped_layout_is_the_generated_one():
    """config/dea_twin.foxglove.json comes from layout_json (python -m dea_twin.ros.foxglove)."""
    from conftest import ROOT
    from dea_twin.ros.foxglove import layout_json
    shipped = json.loads((ROOT / 'config' / 'dea_twin.foxglove.json').read_text())
    assert shipped == json.loads(layout_json('/dea_twin'))
    text = json.dumps(shipped)
    for needle in ('"panelType": "ThreeDee"', '"/dea_twin/scene"', '"followTf": "dea_array"',
                   '"/dea_twin/strokes_stamped.position"', '"headerStamp"',
                   '"panelType": "DiagnosticsSummary"',
                   '"/diagnostics"'):
        assert needle in text, needle
    assert '"/left/dea_twin/scene"' in layout_json('/left/dea_twin')


def test_foxglove_client_publishes_commands(procs, probe):
    """clientPublish advertised; a client's JSON and CDR commands on ~/voltage reach the twin
    (its strokes are Twin.update's); a topic that is not a command topic is refused."""
    from std_msgs.msg import Float64MultiArray as F64
    from dea_twin.ros.topics import STATE_QOS
    proc = procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(SCENE), '--foxglove', '0',
                                '--ros-args', '-r', f'__ns:={NS}'])
    seen = probe.sub(F64, f'{TWIN}/voltage', COMMAND_QOS)
    strokes = probe.sub(F64, f'{TWIN}/strokes', STATE_QOS)
    probe.wait_for(lambda: strokes, timeout=120, what='the twin')
    twin = dea_twin.Twin(dea_twin.load_scene(SCENE))
    with ws_client.connect(f'ws://127.0.0.1:{_port(procs, proc)}', subprotocols=SUBPROTOCOLS,
                           open_timeout=10) as ws:
        client = Client(ws)
        client.read_advertised(set())
        assert 'clientPublish' in client.info['capabilities']
        assert {'cdr', 'json'} <= set(client.info['supportedEncodings'])
        ws.send(json.dumps({'op': 'advertise', 'channels': [
            {'id': 7, 'topic': f'{TWIN}/voltage', 'encoding': 'json',
             'schemaName': 'std_msgs/msg/Float64MultiArray'},
            {'id': 8, 'topic': f'{TWIN}/voltage', 'encoding': 'cdr',
             'schemaName': 'std_msgs/msg/Float64MultiArray'},
            {'id': 9, 'topic': '/elsewhere', 'encoding': 'json',
             'schemaName': 'std_msgs/msg/Float64MultiArray'}]}))
        time.sleep(0.5)
        frame = lambda channel, payload: struct.pack('<BI', 0x01, channel) + payload  # noqa: E731
        for volts, channel, payload in (
                ([3000, 0, 1500], 7, json.dumps({'data': [3000, 0, 1500]}).encode()),
                ([0.0, 2500.0, 0.0], 8, bytes(TS.serialize_cdr(
                    TS.types['std_msgs/msg/Float64MultiArray'](
                        layout=TS.types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0),
                        data=np.array([0.0, 2500.0, 0.0])), 'std_msgs/msg/Float64MultiArray')))):
            expected = twin.update(voltage=[float(v) for v in volts]).stroke
            reached = lambda: (seen and list(seen[-1].data) == [float(v) for v in volts]  # noqa: E731
                               and np.allclose(strokes[-1].data, expected, rtol=1e-6,
                                               atol=ATOL_M))
            end = time.monotonic() + 20
            while not reached() and time.monotonic() < end:
                # again each round (idempotent): the first may go out before the twin's
                # reader has matched the bridge's new writer
                ws.send(frame(9, payload))           # refused: never reaches ROS
                ws.send(frame(channel, payload))
                probe.spin_for(0.5)
            assert reached(), f'the command {volts} from Foxglove'
        # the refused channel made no ROS publisher
        assert probe.node.get_publishers_info_by_topic('/elsewhere') == []
    assert 'may not publish' in procs.log(proc)
    assert procs.stop(proc) == 0, procs.log(proc)


def test_foxglove_websocket_v1_alone_is_refused_by_the_sdk(procs):
    """What docs/ROS.md says of the subprotocols: foxglove-sdk 0.30 takes foxglove.sdk.v1
    only; a client offering just foxglove.websocket.v1 (Foxglove Studio 1.x) is refused."""
    proc = procs.start('twin', ['-m', 'dea_twin.cli', 'run', str(SCENE), '--foxglove', '0'])
    port = _port(procs, proc, timeout=120)
    with pytest.raises(Exception) as refused:
        with ws_client.connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.websocket.v1'],
                               open_timeout=10):
            pass
    assert '400' in str(refused.value) or 'subprotocol' in str(refused.value).lower(), refused.value
    with ws_client.connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.sdk.v1'],
                           open_timeout=10) as ws:
        assert ws.subprotocol == 'foxglove.sdk.v1'
