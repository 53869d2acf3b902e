"""The README's example (python/examples/compare_methods.py) runs as shipped and prints the table it
promises: pnn agrees with PLUS's own reconstruction, trilinear splatting less so."""

import pathlib
import subprocess
import sys

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "examples" / "compare_methods.py"
COLUMNS = ["MAE", "RMSE", "bias", "NCC", "<=2 (ovl)", "<=2 (all)", "cov a", "cov b", "Dice"]


def table_rows(stdout: str) -> dict:
    """The example's summary table as {(a, b): {column: value}}."""
    lines = stdout.splitlines()
    header = next(i for i, line in enumerate(lines) if line.startswith("a ") and "MAE" in line)
    assert set(lines[header + 1]) == {"-"}, "the header is underlined"
    rows = {}
    for line in lines[header + 2 :]:
        if not line.strip():
            break
        a, b, *values = line.split()
        assert len(values) == len(COLUMNS), line
        rows[(a, b)] = dict(zip(COLUMNS, map(float, values)))
    return rows


def test_compare_methods_example_prints_the_comparison_table(plus_dir):
    sequence = plus_dir / "SpinePhantomFreehand.igs.mha"
    config = plus_dir / "config" / "PlusDeviceSet_VolumeReconstructionOnly_SpinePhantom_NN_MEAN.xml"
    reference = plus_dir / "reference" / "VolumeReconstructorTestNNMEANvolumeRef.mha"
    result = subprocess.run(
        [sys.executable, str(EXAMPLE), "--backend", "cpu", str(sequence), str(config), str(reference)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    print(result.stdout)
    rows = table_rows(result.stdout)
    assert set(rows) == {("pnn", "linear"), ("pnn", "PLUS"), ("linear", "PLUS")}
    pnn_plus, linear_plus = rows[("pnn", "PLUS")], rows[("linear", "PLUS")]
    # The same method as PLUS: nearly every voxel within 2 grey levels, near-perfect correlation.
    assert pnn_plus["<=2 (all)"] >= 0.99 and pnn_plus["NCC"] > 0.99
    # A different method: measurably further from PLUS, still strongly correlated.
    assert linear_plus["MAE"] > pnn_plus["MAE"] and 0.8 < linear_plus["NCC"] < pnn_plus["NCC"]
    assert rows[("pnn", "linear")]["Dice"] > 0.9
    # The detailed table of the last pair follows, naming both volumes.
    detail = result.stdout.strip().split("\n\n")[-1]
    assert "coverage linear" in detail and "coverage PLUS" in detail
