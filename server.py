"""Start the dexdash evaluation server: `python server.py [--host HOST] [--port PORT]`."""

import sys

from dexdash.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["serve", *sys.argv[1:]]))
