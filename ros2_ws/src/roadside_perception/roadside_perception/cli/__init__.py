"""roadside_perception.cli."""
