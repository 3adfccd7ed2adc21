"""mirefine.render.variant: variant selection and libLLVM checks; importing mirefine changes no global
state."""
import os
import subprocess
import sys

import pytest

from mirefine.core.errors import InputError
from mirefine.render.variant import use_variant


def run_python(code, **env):
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=120)


def test_import_changes_no_global_state():
    code = (
        "import torch; torch.set_num_threads(2); before = torch.get_num_threads()\n"
        "import mirefine, mirefine.render, mirefine.cli, mirefine.models, mirefine.core.geometry\n"
        "import sys\n"
        "assert torch.get_num_threads() == before, 'torch threads changed'\n"
        "mi = sys.modules.get('mitsuba')\n"
        "assert mi is None or mi.variant() is None, 'a Mitsuba variant was set at import'\n"
        "print('ok')\n")
    done = run_python(code)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


def test_default_variant_is_llvm(mi):
    assert mi.variant() == "llvm_ad_rgb"
    integrator = mi.load_dict({"type": "mirefine_nocs"})      # registered under its name
    assert type(integrator).__name__ == "NocsIntegrator"
    assert integrator.aov_names() == ["depth", "prim"]


def test_unknown_variant_is_named():
    with pytest.raises(InputError, match="variant must be one of .* got 'scalar_rgb'"):
        use_variant("scalar_rgb")


def test_variant_from_the_environment(monkeypatch, mi):
    """``MIREFINE_VARIANT`` picks the variant of a whole process (an explicit argument wins);
    a wrong value is named with the variable."""
    monkeypatch.setenv("MIREFINE_VARIANT", "llvm_ad_rgb")
    assert use_variant().variant() == "llvm_ad_rgb"
    monkeypatch.setenv("MIREFINE_VARIANT", "scalar_spectral")
    with pytest.raises(InputError, match="environment variable MIREFINE_VARIANT must be one of .* 'scalar_spectral'"):
        use_variant()
    assert use_variant("llvm_ad_rgb").variant() == "llvm_ad_rgb"


def test_cuda_variant_without_gpu_says_so():
    import drjit as dr

    if dr.has_backend(dr.JitBackend.CUDA):
        pytest.skip("this machine has a CUDA device")
    from mirefine.core.errors import BackendUnavailableError

    with pytest.raises(BackendUnavailableError, match="needs an NVIDIA GPU"):
        use_variant("cuda_ad_rgb")


def test_missing_llvm_gives_install_instructions():
    code = ("from mirefine.render import use_variant\n"
            "from mirefine.core.errors import BackendUnavailableError\n"
            "try:\n    use_variant()\nexcept BackendUnavailableError as e:\n    print(e)\n")
    done = run_python(code, DRJIT_LIBLLVM_PATH="/nonexistent/libLLVM.so")
    assert done.returncode == 0, done.stderr
    assert "found no usable libLLVM" in done.stdout and "apt-get install -y libllvm19" in done.stdout


def test_old_llvm_is_refused_before_anything_compiles():
    old = [p for p in ("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1", "/usr/lib/x86_64-linux-gnu/libLLVM-14.so.1")
           if os.path.exists(p)]
    if not old:
        pytest.skip("no old libLLVM on this machine to test with")
    code = ("from mirefine.render import use_variant\n"
            "from mirefine.core.errors import BackendUnavailableError\n"
            "try:\n    use_variant()\nexcept BackendUnavailableError as e:\n    print(e)\n")
    done = run_python(code, DRJIT_LIBLLVM_PATH=old[0])
    assert done.returncode == 0, done.stderr
    assert "too old" in done.stdout and "libllvm19" in done.stdout
