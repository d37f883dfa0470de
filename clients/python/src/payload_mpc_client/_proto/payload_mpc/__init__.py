"""Stubs of the ``payload_mpc`` proto package (generated files live in ``v1``)."""
