"""The embedded world: real OSM map sources, SUMO traffic and the ego vehicle."""
