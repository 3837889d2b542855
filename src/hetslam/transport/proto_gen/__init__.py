"""Code generated from proto/ by `python -m hetslam.transport.proto_build`. Do not edit by hand;
tests/unit/test_proto_generated.py fails when it is out of date."""
