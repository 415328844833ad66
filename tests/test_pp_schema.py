import pytest

from btfrig.config import Config, ConfigError
from btfrig.postprocess.shots import DEFAULT_SETTINGS


def test_section_defaults_and_errors():
    import btfrig.postprocess.schema  # noqa: F401 - registers the section

    got = Config.from_dict({"postprocess": {"resolution": 64}}).section("postprocess")
    assert got["resolution"] == 64 and set(got) == set(DEFAULT_SETTINGS)
    with pytest.raises(ConfigError, match="postprocess.dtype"):
        Config.from_dict({"postprocess": {"dtype": "int8"}})
    with pytest.raises(ConfigError, match="postprocess"):
        Config.from_dict({"postprocess": {"resolutoin": 64}})
