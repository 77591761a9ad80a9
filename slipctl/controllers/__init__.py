"""Reference-path following controllers behind one protocol."""
