"""viz: every picture: query views (``query``), what the sensor saw (``sensor``)."""
