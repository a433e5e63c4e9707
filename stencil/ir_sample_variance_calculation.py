"""Sample variance of the IR (range) sensor, from readings logged to ir_data.txt.

Collect the readings with the drone propped up ~0.3 m above the floor, sensor pointing down:

    pidrone echo pidrone/$(hostname)/sensor/range --field range > ir_data.txt

then run this script next to ir_data.txt:

    python ir_sample_variance_calculation.py          # variance + histogram (100 intervals)
    python ir_sample_variance_calculation.py -n 40    # histogram with 40 intervals
    python ir_sample_variance_calculation.py -l       # line chart of the readings instead

The plot opens in a window when there is a display, and is saved to a PNG otherwise (--save):
the histogram to ir_histogram.png, the file ukf2d_written_solutions.tex includes, and the line
chart to ir_line_chart.png, never over the histogram.
Put the printed variance in self.ukf.R and in Section 1.3.3 of ukf2d_written_solutions.tex.
"""

import argparse
import math
import os
import sys
from pathlib import Path

DEFAULT_FILE = "ir_data.txt"


class ReadingsError(ValueError):
    """The readings file is missing, empty or not numbers."""


def find_readings_file(name):
    """The file as given, else next to this script (where the handout says to put it)."""
    path = Path(name)
    if path.is_file():
        return path
    beside = Path(__file__).resolve().parent / name
    if not path.is_absolute() and beside.is_file():
        return beside
    raise ReadingsError(
        f"cannot find {name}: record it first with\n"
        "  pidrone echo pidrone/$(hostname)/sensor/range --field range > ir_data.txt"
    )


def read_readings(path):
    """One reading (metres) per line; blank lines are skipped, anything else is an error."""
    readings = []
    with open(path) as handle:
        for number, line in enumerate(handle, start=1):
            text = line.strip()
            if not text:
                continue
            try:
                value = float(text)
            except ValueError:
                raise ReadingsError(
                    f"{path}:{number}: not a number: {text[:60]!r} "
                    "(record with --field range so each line is one reading)"
                ) from None
            if not math.isfinite(value):
                raise ReadingsError(f"{path}:{number}: not a finite reading: {text!r}")
            readings.append(value)
    if len(readings) < 2:
        raise ReadingsError(f"{path} holds {len(readings)} reading(s); a variance needs at least 2")
    return readings


def sample_variance(readings):
    """The unbiased sample variance (divides by n - 1), in m^2."""
    n = len(readings)
    mean = sum(readings) / n
    return sum((r - mean) ** 2 for r in readings) / (n - 1)


HISTOGRAM_FILE = Path("ir_histogram.png")  # the figure the .tex includes
LINE_CHART_FILE = Path("ir_line_chart.png")


def plot(readings, variance, intervals, line_chart, save_path):
    import matplotlib

    if save_path or not (os.environ.get("DISPLAY") or sys.platform in ("darwin", "win32")):
        matplotlib.use("Agg")
        save_path = save_path or (LINE_CHART_FILE if line_chart else HISTOGRAM_FILE)
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    if line_chart:
        ax.plot(readings, lw=0.8, color="tab:orange")
        ax.set_xlabel("reading number")
        ax.set_ylabel("range (m)")
    else:
        ax.hist(readings, bins=intervals, color="tab:orange", edgecolor="white", linewidth=0.3)
        ax.set_xlabel("range (m)")
        ax.set_ylabel("count")
    ax.set_title(f"{len(readings)} IR readings, sample variance {variance:.3e} m²")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    if save_path:
        fig.savefig(save_path, dpi=110)
        print(f"plot saved to {save_path}")
    else:
        plt.show()


def main(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("-f", "--file", default=DEFAULT_FILE, help="readings file (ir_data.txt)")
    parser.add_argument(
        "-l", "--line", action="store_true", help="line chart instead of a histogram"
    )
    parser.add_argument(
        "-n",
        "--intervals",
        type=int,
        default=100,
        metavar="N",
        help="number of histogram intervals (default 100)",
    )
    parser.add_argument(
        "--save",
        type=Path,
        metavar="PNG",
        help=f"save the plot instead of showing it (without a display: {HISTOGRAM_FILE}, "
        f"or {LINE_CHART_FILE} with -l)",
    )
    parser.add_argument("--no-plot", action="store_true", help="print the variance only")
    args = parser.parse_args(argv)
    if args.intervals < 1:
        parser.error("-n needs a positive number of intervals")
    if args.line and args.save is not None and args.save.name == HISTOGRAM_FILE.name:
        parser.error(
            f"-l draws the line chart, and {HISTOGRAM_FILE} is the histogram your "
            f"ukf2d_written_solutions.tex includes: save the line chart as {LINE_CHART_FILE} "
            "(the default with -l) or another name"
        )
    try:
        readings = read_readings(find_readings_file(args.file))
    except (ReadingsError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    variance = sample_variance(readings)
    print(f"{len(readings)} readings, mean {sum(readings) / len(readings):.4f} m")
    print(f"sample variance: {variance:.6e} m^2  (standard deviation {math.sqrt(variance):.4f} m)")
    if not args.no_plot:
        plot(readings, variance, args.intervals, args.line, args.save)
    return 0


if __name__ == "__main__":
    sys.exit(main())
