from tests.fixtures.serving import serving  # noqa: F401 - the fixture, for every test here
