# One image with both binaries; docker-compose.yml runs it as the service and as two agents.
# (Docker has no engine on the development machines: this file is written for operators and
# is not exercised by CI.)
FROM debian:12 AS build
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends \
      ca-certificates curl build-essential libopencv-dev opencv-data clang libclang-dev \
      pkg-config protobuf-compiler && rm -rf /var/lib/apt/lists/*
RUN curl -sSf https://sh.rustup.rs | sh -s -- -y --profile minimal
ENV PATH=/root/.cargo/bin:$PATH
WORKDIR /src
COPY . .
RUN cargo build --release --bins -p portrait-service -p robot-agent

FROM debian:12-slim
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends \
      ca-certificates libopencv-core406 libopencv-imgproc406 libopencv-imgcodecs406 \
      libopencv-objdetect406 opencv-data && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/portrait-service /src/target/release/robot-agent /usr/local/bin/
RUN useradd --system --home /var/lib/painter painter && mkdir -p /var/lib/painter && chown painter /var/lib/painter
USER painter
WORKDIR /var/lib/painter
