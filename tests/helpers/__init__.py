"""Helpers shared by the tests: meshes and grids built in code, the command line as a user runs it,
and the phantom cases of the registration and reliability tests."""
