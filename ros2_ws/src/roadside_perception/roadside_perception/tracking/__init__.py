"""roadside_perception.tracking."""
