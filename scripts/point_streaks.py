#!/usr/bin/env python3
"""How an agent's points follow one another, read from a GIF that `pixel-perfect record` wrote.

    pixel-perfect record --model RUN --out games.gif --games 20 --scale 1 --max-steps 80000
    scripts/point_streaks.py games.gif

Prints, over the games in the GIF: the points won and lost; how often a point is lost after a
lost point and after a won one (within a game); and the commonest numbers of steps between
two points the agent won in a row. Needs Pillow (`pip install pillow`) and a GIF at scale 1
and stride 1 (160 x 210 frames, one per step).

The score is read from the screen: each side's digits (the computer's on the left, the
agent's on the right, in the top 22 rows) change when that side scores, and both return to
the first frame's 0 when a game ends and the next begins (its 21st point is never shown: the
side that had 20 scored it).
"""

import sys
from collections import Counter

from PIL import Image, ImageSequence


def points(path):
    """Each game's points in order, 'W' (the agent's) or 'L' (the computer's), with the step of each."""
    games, game = [], []
    zero = previous = None
    for step, frame in enumerate(ImageSequence.Iterator(Image.open(path))):
        frame = frame.convert("RGB")
        if frame.size != (160, 210):
            sys.exit(f"{path}: frames are {frame.size[0]} x {frame.size[1]}; record with --scale 1")
        sides = (frame.crop((0, 0, 80, 22)).tobytes(), frame.crop((80, 0, 160, 22)).tobytes())
        if zero is None:
            zero = previous = sides
            continue
        if sides != previous:
            if sides == zero:
                # The screen shows 20 at most: the game's last point is the reset itself.
                for who in "WL":
                    if sum(w == who for _, w in game) == 20:
                        game.append((step, who))
                games.append(game)
                game = []
            else:
                for side, who in ((0, "L"), (1, "W")):
                    if sides[side] != previous[side] and sides[side] != zero[side]:
                        game.append((step, who))
        previous = sides
    if game:
        games.append(game)
    return games


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    games = points(sys.argv[1])
    won = sum(who == "W" for game in games for _, who in game)
    lost = sum(who == "L" for game in games for _, who in game)
    after = {"W": Counter(), "L": Counter()}
    gaps = Counter()
    for game in games:
        for (s0, a), (s1, b) in zip(game, game[1:]):
            after[a][b] += 1
            if a == b == "W":
                gaps[s1 - s0] += 1
    print(f"{len(games)} games (the last may be cut short), {won} points won, {lost} lost")
    for before, name in (("L", "a lost point"), ("W", "a won point")):
        n = sum(after[before].values())
        share = after[before]["L"] / n if n else float("nan")
        print(f"after {name}: {after[before]['L']} of the next {n} lost ({share:.1%})")
    common = ", ".join(f"{gap} ({count})" for gap, count in gaps.most_common(6))
    print(f"steps between two points won in a row, the commonest (times): {common}")


if __name__ == "__main__":
    main()
