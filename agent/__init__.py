"""swarmx agent package."""
