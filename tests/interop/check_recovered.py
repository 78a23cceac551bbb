"""Cuts a recording at a random byte offset, has `slipstream recover` rebuild it, and reads
the result with Foxglove's Python `mcap` reader (CRCs checked).

usage: check_recovered.py SLIPSTREAM RECORDING.mcap WORKDIR
"""

import os
import random
import subprocess
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def count(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        return sum(1 for _ in reader.iter_decoded_messages())


def main(slipstream, recording, workdir):
    data = open(recording, "rb").read()
    total = count(recording)
    seed = random.randrange(1 << 30)
    cut = random.Random(seed).randrange(len(data) // 10, len(data))
    damaged, recovered = os.path.join(workdir, "cut.mcap"), os.path.join(workdir, "recovered.mcap")
    with open(damaged, "wb") as f:
        f.write(data[:cut])
    subprocess.run([slipstream, "recover", damaged, "-o", recovered], check=True)
    saved = count(recovered)
    ok = 0 < saved <= total
    print(f"{'ok  ' if ok else 'FAIL'} cut at byte {cut} of {len(data)} (seed {seed}): {saved} of {total} messages read back")
    print(f"{int(ok)} passed, {int(not ok)} failed")
    return 0 if ok else 1


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    sys.exit(main(*sys.argv[1:]))
