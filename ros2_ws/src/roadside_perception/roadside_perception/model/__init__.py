"""roadside_perception.model."""
