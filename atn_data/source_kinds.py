"""The source kinds `atn-data import` reads, as `source_format` names them in a recording's
provenance, and what each is in words (for `atn-data info` and the import summary)."""

from __future__ import annotations

KINDS = {
    "comma": "Comma.ai research dataset 2016 (camera/ + log/ HDF5)",
    "comma2k19": "comma2k19 segment (video.hevc, processed_log/, global_pose/)",
    "udacity": "Udacity simulator recording (driving_log.csv + IMG/)",
    "udacity-bag": "Udacity Challenge 2 ROS1 bag",
    "udacity-drive": "atn-data drive recording of the Udacity simulator",
    "donkey": "DonkeyCar tub v2 (manifest.json, catalogs, images/)",
}


def describe(kind: str) -> str:
    """`kind, what it is`, or the kind alone when it is not one of ours."""
    return f"{kind}, {KINDS[kind]}" if kind in KINDS else kind
