"""roadside_perception.ros."""
