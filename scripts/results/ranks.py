"""Rank statistics shared by the results and curation scripts (plain Python, no numpy)."""
import math


def rankdata(values):
    """Ranks 0..n-1 with ties given their average rank."""
    order = sorted(range(len(values)), key=lambda i: values[i])
    ranks = [0.0] * len(values)
    i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and values[order[j + 1]] == values[order[i]]:
            j += 1
        for k in range(i, j + 1):
            ranks[order[k]] = (i + j) / 2
        i = j + 1
    return ranks


def spearman(xs, ys):
    """Spearman's rank correlation (ties averaged); nan when either side is constant."""
    rx, ry = rankdata(xs), rankdata(ys)
    mx, my = sum(rx) / len(rx), sum(ry) / len(ry)
    cov = sum((a - mx) * (b - my) for a, b in zip(rx, ry))
    var = sum((a - mx) ** 2 for a in rx) * sum((b - my) ** 2 for b in ry)
    return cov / math.sqrt(var) if var > 0 else float("nan")


def auroc(good, bad):
    """AUROC of scores for telling `good` from `bad` (ties count half) and its Hanley-McNeil (1982)
    standard error; (None, None) when a side is empty."""
    if not good or not bad:
        return None, None
    a = sum((g > b) + 0.5 * (g == b) for g in good for b in bad) / (len(good) * len(bad))
    q1, q2 = a / (2 - a), 2 * a * a / (1 + a)
    n1, n2 = len(good), len(bad)
    var = (a * (1 - a) + (n1 - 1) * (q1 - a * a) + (n2 - 1) * (q2 - a * a)) / (n1 * n2)
    return a, math.sqrt(max(var, 0.0))
