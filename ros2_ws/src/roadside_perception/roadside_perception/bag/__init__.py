"""roadside_perception.bag."""
