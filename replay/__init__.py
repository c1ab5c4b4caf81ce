"""v2c2v replay: log readers/writers and the vehicle-and-road simulator."""
