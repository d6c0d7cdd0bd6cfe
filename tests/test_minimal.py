"""`import usdmat` stays light (STYLE habit 4)."""

import subprocess
import sys


def test_import_does_not_load_heavy_modules():
    code = (
        "import sys, usdmat; "
        "heavy = [m for m in ('torch', 'dask', 'distributed', 'onnxruntime', 'pxr', 'OpenImageIO', 'MaterialX') "
        "if m in sys.modules]; print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == ""


def test_public_api_resolves():
    import usdmat

    for name in ("Svbsdf", "UsdmatError", "InputError", "Scan"):
        assert getattr(usdmat, name) is not None
