# portrait-service + two simulated robot agents. `docker compose up --build`, then
# open http://localhost:8080/. Set GEMINI_API_KEY in the environment to use Gemini.
services:
  agent-1:
    build: { context: ., dockerfile: deploy/Dockerfile }
    command: ["robot-agent", "serve", "--listen", "0.0.0.0:50051", "--driver", "sim", "--robot-id", "sim-1"]
    environment:
      # Required off loopback; the portrait-service sends the same value.
      AGENT_TOKEN: ${AGENT_TOKEN:?set AGENT_TOKEN (e.g. openssl rand -hex 32)}
  agent-2:
    build: { context: ., dockerfile: deploy/Dockerfile }
    command: ["robot-agent", "serve", "--listen", "0.0.0.0:50051", "--driver", "sim", "--robot-id", "sim-2"]
    environment:
      # Required off loopback; the portrait-service sends the same value.
      AGENT_TOKEN: ${AGENT_TOKEN:?set AGENT_TOKEN (e.g. openssl rand -hex 32)}
  portrait-service:
    build: { context: ., dockerfile: deploy/Dockerfile }
    command: ["portrait-service", "serve", "--listen", "0.0.0.0:8080",
              "--database", "sqlite:///var/lib/painter/painter.db",
              "--robot", "http://agent-1:50051", "--robot", "http://agent-2:50051"]
    environment:
      GEMINI_API_KEY: ${GEMINI_API_KEY:-}
      # Off loopback the service refuses to start without an admin key (fleet endpoints).
      PAINTER_ADMIN_KEY: ${PAINTER_ADMIN_KEY:?set PAINTER_ADMIN_KEY (e.g. openssl rand -hex 32)}
      # Optional client keys (comma-separated); unset: uploads open, listing admin-only.
      PAINTER_API_KEYS: ${PAINTER_API_KEYS:-}
      # The agents' token, sent to every --robot.
      PAINTER_ROBOT_TOKEN: ${AGENT_TOKEN:?set AGENT_TOKEN (e.g. openssl rand -hex 32)}
      RUST_LOG: info
    ports: ["8080:8080"]
    volumes: ["painter-data:/var/lib/painter"]
    depends_on: [agent-1, agent-2]
volumes:
  painter-data: {}
