"""ieds_bench_bridge: bench bridge (DBC/CAN codec, bus, emulator, bags, launcher)."""

__version__ = "0.1.0"
