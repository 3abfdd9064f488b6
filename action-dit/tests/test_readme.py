import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_example_runs(tmp_path):
    text = README.read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    assert "/tmp/action-dit-tiny" in code
    exec(compile(code.replace("/tmp/action-dit-tiny", str(tmp_path / "ckpt")), str(README), "exec"), {})
    assert (tmp_path / "ckpt" / "model.safetensors").is_file()
