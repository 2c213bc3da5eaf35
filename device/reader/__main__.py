"""`python -m device.reader CTRL SAMPLES FRAMES WAKE`: a driver's reader process (see
`device.reader.child`); started by `device.reader.parent.ProcessReader`, not by hand."""

import sys

from device.reader.child import main

sys.exit(main())
