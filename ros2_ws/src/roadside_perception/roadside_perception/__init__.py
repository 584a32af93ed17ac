"""roadside_perception."""
