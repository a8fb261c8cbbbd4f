"""Linear probe of Fc: how well each cell names the category of the object under it.

Fits an 8-way logistic regression (softmax, full-batch gradient descent with momentum, a little
L2) on the standardised object cells of one dump and scores it on another
(both from `cargo run --release -p sketchgrasp-research --example fc_probe`). Usage:
    .venv/bin/python research/fc_probe.py TRAIN_DUMP TEST_DUMP CHANNELS [--grid HxW] [--context]
`--grid` is Fc's size (the example prints it; 30x40 is stride 8 at 320×240). `--context` adds
the 8 neighbouring cells' features (a 3×3 window) to each cell's.
"""
import argparse

import numpy as np

CATEGORIES = "apple banana cup knife mouse screwdriver toothbrush toothpaste".split()


def load(path, channels, fh, fw):
    rows = np.fromfile(path, dtype=np.float32).reshape(-1, fh, fw, channels + 2)
    return rows[..., 0].view(np.int32), rows[..., 2:]


def with_context(x):
    n, h, w, c = x.shape
    p = np.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)))
    return np.concatenate([p[:, dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)], -1)


def fit_softmax(x, y, k, iters=500, lr=0.5, l2=1e-4):
    n, d = x.shape
    w, b = np.zeros((d, k)), np.zeros(k)
    vw, vb = np.zeros_like(w), np.zeros_like(b)
    onehot = np.eye(k)[y]
    for _ in range(iters):
        z = x @ w + b
        p = np.exp(z - z.max(1, keepdims=True))
        p /= p.sum(1, keepdims=True)
        g = (p - onehot) / n
        vw = 0.9 * vw + x.T @ g + l2 * w
        vb = 0.9 * vb + g.sum(0)
        w, b = w - lr * vw, b - lr * vb
    return w, b


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("train")
    ap.add_argument("test")
    ap.add_argument("channels", type=int)
    ap.add_argument("--grid", default="30x40")
    ap.add_argument("--context", action="store_true")
    a = ap.parse_args()
    fh, fw = (int(v) for v in a.grid.split("x"))
    (yt, xt), (ya, xa) = load(a.train, a.channels, fh, fw), load(a.test, a.channels, fh, fw)
    if a.context:
        xt, xa = with_context(xt), with_context(xa)
    mt, ma = yt >= 0, ya >= 0
    xt, yt, xa, ya = xt[mt], yt[mt], xa[ma], ya[ma]
    mu, sd = xt.mean(0), xt.std(0) + 1e-6
    xt, xa = (xt - mu) / sd, (xa - mu) / sd
    w, b = fit_softmax(xt, yt, len(CATEGORIES))
    pred = np.argmax(xa @ w + b, 1)
    fitted = (np.argmax(xt @ w + b, 1) == yt).mean()
    print(f"fitted cells: {100 * fitted:.1f} % right")
    print(f"object cells: {len(yt)} fitted, {len(ya)} scored; accuracy {100 * (pred == ya).mean():.1f} %")
    for i, c in enumerate(CATEGORIES):
        sel = ya == i
        if sel.any():
            print(f"  {c:<12} {100 * (pred[sel] == i).mean():5.1f} % of {sel.sum()} cells")


if __name__ == "__main__":
    main()
