"""Protocols that drive the walls: sample preparation (growth and settling), the servo and
strain control laws, the measures a test reads from its walls, and the biaxial test."""
