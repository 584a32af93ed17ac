"""roadside_perception.synth."""
