"""Descriptor lookup: the 3D label of the most similar map descriptor, for every query keypoint.

The no-learning yardstick of docs/components/d2s.md: for each depth-labelled keypoint of the query
frames, take the label of the map keypoint whose descriptor has the highest cosine similarity and
report the distance to the query keypoint's own label (median, share within 10 cm).

Usage (numpy only):
    python descriptor_lookup.py RUN/labels_real QUERIES/labels_real

RUN is a `descsynth run` folder (its `labels_real` stage holds the map frames' keypoints,
descriptors and registered-depth labels); QUERIES is a run whose training list is the query list
(stop it once its `labels_real` stage is written), so that the query frames are described and
labelled the same way.
"""

import glob
import sys

import numpy as np


def load(folder):
    return [np.load(f) for f in sorted(glob.glob(folder + "/images/*.npz"))]


def unit(d):
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def main(map_dir, query_dir):
    mp = load(map_dir)
    desc = unit(np.concatenate([z["descriptors"][z["valid"]] for z in mp]).astype(np.float64))
    pts = np.concatenate([z["points3D"][z["valid"]] for z in mp])
    errors, sims = [], []
    for z in load(query_dir):
        d = unit(z["descriptors"][z["valid"]].astype(np.float64))
        s = d @ desc.T
        best = s.argmax(axis=1)
        errors.append(np.linalg.norm(pts[best] - z["points3D"][z["valid"]], axis=1))
        sims.append(s.max(axis=1))
    e = np.concatenate(errors) * 100.0
    s = np.concatenate(sims)
    print(f"map keypoints {len(desc)}, labelled query keypoints {len(e)}")
    print(f"median {np.median(e):.1f} cm, within 10 cm {(e < 10).mean():.3f}")
    print("similarity of correct (< 5 cm) lookups, 10/50/90 %:",
          np.quantile(s[e < 5], [0.1, 0.5, 0.9]).round(3))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
