"""``python -m usd_plugin``: print how to make a DCC (usdview, Houdini, ...) load the minwarp schema.

    python -m usd_plugin            # export PXR_PLUGINPATH_NAME=/abs/usd_plugin/resources[:$PXR_PLUGINPATH_NAME]
    python -m usd_plugin --value    # /abs/usd_plugin/resources

Exit code 0. The variable must be set before the DCC (or ``pxr``) starts.
"""

from __future__ import annotations

import argparse
import sys

from usd_plugin.register import plugin_path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m usd_plugin", description=__doc__.splitlines()[0])
    parser.add_argument("--value", action="store_true", help="print only the directory, no shell syntax")
    args = parser.parse_args(argv)
    path = str(plugin_path())
    if args.value:
        print(path)
    else:
        print(f"export PXR_PLUGINPATH_NAME={path}${{PXR_PLUGINPATH_NAME:+:$PXR_PLUGINPATH_NAME}}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
