#!/usr/bin/env python3
"""GETs an Orthanc REST path and prints the JSON answer (the PACS test's view of what Orthanc
stored). Usage: orthanc.py PORT PATH   e.g. orthanc.py 8042 /instances
Exit status 1 (and the error on stderr) when Orthanc does not answer."""
import json
import sys
import urllib.request

port, path = sys.argv[1], sys.argv[2]
try:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=5) as r:
        print(json.dumps(json.load(r)))
except Exception as e:  # the test reads the reason
    print(f"{path}: {e}", file=sys.stderr)
    sys.exit(1)
