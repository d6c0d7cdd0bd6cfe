"""`import usdmat` stays light (docs/ARCHITECTURE.md, Runtime rules)."""

from conftest import heavy_modules_loaded_by


def test_import_does_not_load_heavy_modules():
    assert heavy_modules_loaded_by("import usdmat") == []


def test_public_api_resolves():
    import usdmat

    for name in ("Svbsdf", "UsdmatError", "InputError", "Scan"):
        assert getattr(usdmat, name) is not None


def test_public_names_are_the_lazy_ones():
    """`__all__` is spelled out for static tools; it must name exactly the lazily imported API."""
    import usdmat

    assert set(usdmat.__all__) == set(usdmat._LAZY) | {"__version__"}
    assert len(usdmat.__all__) == len(set(usdmat.__all__))
