// The pidrone images, built in order (the drone image starts from the base image), for any
// platform. Run from the repository root (bake reads paths from the working directory):
//
//   docker buildx bake -f docker/docker-bake.hcl --load                  # both, this machine
//   docker buildx bake -f docker/docker-bake.hcl --set '*.platform=linux/arm64' --load drone
//   PIP_EXTRA_INDEX_URL=... docker buildx bake -f docker/docker-bake.hcl \
//       --set '*.platform=linux/arm/v7' --load drone                     # see README.md
//
// PIDRONE_TAG names the images (pidrone-base:TAG, pidrone-drone:TAG); the compose files read the
// same variable, with the same default.

variable "PIDRONE_TAG" {
  default = "0.1.0"
}

variable "PIP_EXTRA_INDEX_URL" {
  default = ""
}

group "default" {
  targets = ["base", "drone"]
}

target "base" {
  context    = "."
  dockerfile = "docker/Dockerfile.base"
  args = {
    PIP_EXTRA_INDEX_URL = PIP_EXTRA_INDEX_URL
  }
  tags = ["pidrone-base:${PIDRONE_TAG}"]
}

// The base's builder stage: every wheel, and the drone's copy of ours (/wheels/drone).
target "wheels" {
  context    = "."
  dockerfile = "docker/Dockerfile.base"
  target     = "builder"
  args = {
    PIP_EXTRA_INDEX_URL = PIP_EXTRA_INDEX_URL
  }
}

target "drone" {
  context    = "."
  dockerfile = "docker/Dockerfile.drone"
  // FROM ${BASE_IMAGE} resolves to the base target built above, not to a registry.
  contexts = {
    "pidrone-base"   = "target:base"
    "pidrone-wheels" = "target:wheels"
  }
  args = {
    BASE_IMAGE   = "pidrone-base"
    WHEELS_IMAGE = "pidrone-wheels"
  }
  tags = ["pidrone-drone:${PIDRONE_TAG}"]
}
