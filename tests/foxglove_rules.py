"""What Foxglove's JSON Schema reader takes (its studio-base ``parseJsonSchema``), for the tests of
the MCAP export and the live stream: a flat message schema must be an object whose every
property has one type the reader knows; a list of types (``["number", "null"]``) is refused."""


def foxglove_reads(schema):
    assert schema["type"] == "object"
    for name, prop in schema["properties"].items():
        assert prop["type"] in ("boolean", "string", "number", "integer"), (name, prop)
