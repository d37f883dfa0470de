#!/usr/bin/env sh
# Regenerates the committed gRPC stubs from proto/ (see regen.py); run after editing the proto.
exec "${PYTHON:-python3}" "$(dirname "$0")/regen.py" "$@"
