"""ieds_plant: plant core (parameters, model, analysis)."""

__version__ = "0.1.0"
