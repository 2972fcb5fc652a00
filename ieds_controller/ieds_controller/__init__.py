"""ieds_controller: controller core (synthesis, PD-HCI, metrics, scenarios)."""

__version__ = "0.1.0"
