import os

import pytest

os.environ.setdefault("JSBSIM_DEBUG", "0")


@pytest.fixture(scope="session")
def ci_smoke_reference(tmp_path_factory):
    """The messages of a complete lockstep ``hil run ci_smoke`` (tests/tools/test_crashlogs.py), run once per session
    for the kill -9 tests there and in tests/fuzz."""
    from tests.tools.test_crashlogs import complete_run

    return complete_run(tmp_path_factory.mktemp("ref"))
