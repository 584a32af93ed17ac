"""roadside_perception.evaluation."""
