"""swarmx sim package."""
