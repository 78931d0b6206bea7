#!/usr/bin/env bash
# How examples/speech.wav was made: espeak-ng (Debian package) speaking an English text,
# converted to 16 kHz mono 16-bit with sox. The speech is synthetic, so it carries no licence
# concerns; any real recording works the same way with `gesturegen synth`.
set -euo pipefail
cd "$(dirname "$0")"
espeak-ng -v en-us -s 150 -w speech_raw.wav \
  "Hello, and welcome. Today I want to show you how speech can drive gestures. When I stress a word, my hands move with it. And when I pause, they come back to rest."
sox speech_raw.wav -r 16000 -c 1 -b 16 speech.wav
rm speech_raw.wav
