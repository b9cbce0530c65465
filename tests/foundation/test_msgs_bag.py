"""Every gear_rattle_msgs message type that can travel on a topic (msg/ and the action's goal,
result and feedback; see foundation_support.bag_type_names for what is left out), serialized by rclpy
(CDR), is written to an MCAP rosbag2 bag with rosbags and read back equal, by rosbags and by
mcap + mcap_ros2, with the ros2msg schema (root definition and its dependencies) embedded in
the MCAP file."""

from __future__ import annotations

import pytest

from foundation_support import (
    bag_type_names,
    constants,
    diff,
    interface_definitions,
    plain,
    rosbags_typestore,
    sample_message,
)

pytestmark = pytest.mark.ros


def _topic(type_name: str) -> str:
    return "/rattle_bag_test/" + type_name.replace("/", "_")


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """Write one bag holding two messages of every type; return (bag dir, {topic: [rclpy msgs]})."""
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer

    typestore = rosbags_typestore()
    path = tmp_path_factory.mktemp("bag") / "all_types"
    expected: dict[str, list] = {}
    stamp = 1_700_000_000_000_000_000
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for type_name in bag_type_names():
            conn = writer.add_connection(_topic(type_name), type_name, typestore=typestore)
            for seed in (1, 2):
                msg = sample_message(type_name, seed=seed)
                writer.write(conn, stamp, serialize_message(msg))
                stamp += 1000
                expected.setdefault(_topic(type_name), []).append(msg)
    return path, expected


def _mcap_file(path):
    files = sorted(path.glob("*.mcap"))
    assert len(files) == 1, f"expected one .mcap file in {path}, found {files}"
    return files[0]


def test_bag_is_mcap_with_metadata(bag):
    path, expected = bag
    assert (path / "metadata.yaml").is_file()
    with open(_mcap_file(path), "rb") as f:
        assert f.read(8) == b"\x89MCAP0\r\n"


def test_rosbags_reads_back_equal(bag):
    from rclpy.serialization import deserialize_message
    from rosbags.rosbag2 import Reader

    path, expected = bag
    typestore = rosbags_typestore()
    seen: dict[str, int] = {}
    with Reader(path) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == {_topic(t): t for t in bag_type_names()}
        for conn, _, raw in reader.messages():
            i = seen.get(conn.topic, 0)
            seen[conn.topic] = i + 1
            original = expected[conn.topic][i]
            # (bytes are not compared: Fast CDR leaves alignment padding uninitialised)
            assert deserialize_message(bytes(raw), type(original)) == original
            decoded = typestore.deserialize_cdr(raw, conn.msgtype)
            differences = diff(plain(original), plain(decoded))
            assert not differences, f"rosbags read {conn.msgtype} differently: {differences}"
            assert constants(decoded) == constants(original), conn.msgtype
            # and what rosbags serializes, rclpy reads back equal (a player writing with rosbags)
            assert deserialize_message(bytes(typestore.serialize_cdr(decoded, conn.msgtype)), type(original)) == original
    assert seen == {topic: 2 for topic in expected}


def test_mcap_ros2_reads_back_equal_with_embedded_schemas(bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path, expected = bag
    seen: dict[str, int] = {}
    schemas = {}
    with open(_mcap_file(path), "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, _message, decoded in reader.iter_decoded_messages():
            schemas[schema.name] = schema
            assert schema.encoding == "ros2msg"
            assert channel.message_encoding == "cdr"
            i = seen.get(channel.topic, 0)
            seen[channel.topic] = i + 1
            original = expected[channel.topic][i]
            differences = diff(plain(original), plain(decoded))
            assert not differences, f"mcap_ros2 read {schema.name} differently: {differences}"
    assert seen == {topic: 2 for topic in expected}

    # Schemas: root definition first, then every dependency as "MSG: pkg/Name" sections.
    definitions = interface_definitions()
    assert set(schemas) == set(bag_type_names())
    for name, schema in schemas.items():
        text = schema.data.decode()
        root, *deps = text.split("\n" + "=" * 80 + "\n")
        dep_names = {_short(d.splitlines()[0].removeprefix("MSG: ").strip()) for d in deps}
        needed = _dependencies(definitions[name], name.split("/")[0])
        assert needed <= dep_names, f"{name}: schema lacks {needed - dep_names}"
        if "std_msgs/Header header" in definitions[name]:
            assert {"std_msgs/Header", "builtin_interfaces/Time"} <= dep_names


def _short(type_name: str) -> str:
    """'pkg/msg/Name' or 'pkg/Name' -> 'pkg/Name'."""
    parts = type_name.split("/")
    return f"{parts[0]}/{parts[-1]}"


def _dependencies(definition: str, package: str) -> set[str]:
    """Complex types used directly in a message definition, as 'pkg/Name'."""
    out = set()
    for line in definition.splitlines():
        line = line.split("#", 1)[0].strip()
        parts = line.split()
        if len(parts) < 2 or "=" in line:  # blank, comment or constant
            continue
        typ = parts[0].split("[")[0].split("<")[0]
        if "/" in typ:
            out.add(_short(typ))
        elif typ[0].isupper():
            out.add(f"{package}/{typ}")
    return out
