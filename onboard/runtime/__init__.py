"""The live onboard runtime: rate keeper, CAN bus adapter, damping arbiter, loop."""
