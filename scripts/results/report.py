"""What the results scripts share: their command line and the header of the Markdown they print."""
import argparse
import datetime


def parse_args(source: str, source_help: str, command: bool = True) -> argparse.Namespace:
    """`SOURCE [--command CMD] [--date YYYY-MM-DD] [--note TEXT]` (--command required when `command`)."""
    ap = argparse.ArgumentParser()
    ap.add_argument(source, help=source_help)
    if command:
        ap.add_argument("--command", required=True, help="the vigil command that produced SOURCE")
    ap.add_argument("--date", default=datetime.date.today().isoformat())
    ap.add_argument("--note", default="", help="a paragraph printed under the header")
    return ap.parse_args()


def header(title: str, provenance: str, note: str) -> None:
    """The title, the provenance line (command, date, ...) and the optional note."""
    print(f"# {title}\n")
    print(provenance + "\n")
    if note:
        print(note + "\n")
