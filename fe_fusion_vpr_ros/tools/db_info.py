"""``fe-fusion-vpr db-info DIR``: what a place database holds, without loading the index.

Prints the manifest (model fingerprint, dimension, index type, counts, file sizes) of the
current version; ``--verify`` also runs every check a load makes (digests, counts) and
loads the index, which reads the whole map.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from fe_fusion_vpr_ros.database.place_database import PlaceDatabase
from fe_fusion_vpr_ros.database.storage import read_manifest, resolve_version

__all__ = ['main']


def main(argv: Sequence[str] | None = None) -> int:
    """Print the manifest of a database directory; returns 0, or raises DatabaseError."""
    parser = argparse.ArgumentParser(prog='fe-fusion-vpr db-info', description=__doc__)
    parser.add_argument('directory', type=Path, help='place database directory')
    parser.add_argument('--verify', action='store_true',
                        help='check every file digest and count and load the index')
    args = parser.parse_args(list(argv or []))
    version = resolve_version(args.directory)
    manifest = read_manifest(version)
    params = ', '.join(f'{name}={value}' for name, value in sorted(manifest.index.params.items()))
    print(f'place database   {args.directory}')
    print(f'version          {version.name}')
    print(f'format           {manifest.format} v{manifest.format_version} ({manifest.created_by})')
    print(f'places           {manifest.place_count}')
    print(f'dimension        {manifest.dimension} ({manifest.metric})')
    print(f'model            {manifest.model_fingerprint}')
    print(f'index            {manifest.index.kind} [{manifest.index.factory_string}] {params}')
    for digest in manifest.files:
        print(f'file             {digest.name:<14} {digest.size_bytes:>14,d} B  sha256 {digest.sha256[:16]}')
    if args.verify:
        database = PlaceDatabase.load(args.directory, model_fingerprint=None, dimension=None)
        print(f'verified         {len(database)} places: digests, counts and index load OK')
        print(f'features         {database.places_with_features} places carry geometric-verification features')
    return 0
