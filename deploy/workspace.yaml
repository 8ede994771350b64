# The webserver's and the daemon's workspace: the code location is a separate gRPC code server
# (the `code-location` service of docker-compose.yml, the image's default command).
load_from:
  - grpc_server:
      host: code-location
      port: 4000
      location_name: howto3d
