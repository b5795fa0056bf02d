"""Two independent ROS 2 CDR decoders for tests: mcap-ros2-support's dynamic decoder and
rosbags' type store, both built from the ros2msg schema text stored in the MCAP."""

from mcap_ros2._dynamic import generate_dynamic
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

SEP = "=" * 80 + "\n"


def decode_mcap_ros2(schema_name: str, schema_text: str, data: bytes):
    return generate_dynamic(schema_name, schema_text)[schema_name](bytes(data))


def rosbags_types(schema_name: str, schema_text: str) -> dict:
    parts = schema_text.split(SEP)
    types = dict(get_types_from_msg(parts[0], schema_name))
    for part in parts[1:]:
        first, rest = part.split("\n", 1)
        assert first.startswith("MSG: "), first
        pkg, name = first[5:].strip().split("/")
        types.update(get_types_from_msg(rest, f"{pkg}/msg/{name}"))
    return types


def decode_rosbags(schema_name: str, schema_text: str, data: bytes, store=Stores.EMPTY):
    """With ``store=Stores.EMPTY`` the types come from the schema text; with a ROS 2
    distribution's store (e.g. ``Stores.ROS2_HUMBLE``) standard types use that
    distribution's own definitions and only missing ones come from the schema."""
    ts = get_typestore(store)
    known = set(ts.fielddefs)
    ts.register({k: v for k, v in rosbags_types(schema_name, schema_text).items() if k not in known})
    return ts.deserialize_cdr(bytes(data), schema_name)
